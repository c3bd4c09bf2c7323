// tandem_client as separate processes against a server on loopback: a
// client killed mid-sequence and restarted resumes its session without
// losing keyframes; three clients stream at once.
#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include <chrono>
#include <cstdio>
#include <filesystem>
#include <map>
#include <regex>
#include <set>
#include <sstream>
#include <thread>

#include <gtest/gtest.h>

#include "service_test_utils.h"
#include "tandem/common/io.h"
#include "tandem/render/sequence.h"
#include "tandem/service/mapping_server.h"
#include "test_utils.h"

namespace tandem::net {
namespace {

double Seconds(std::chrono::steady_clock::time_point t0) {
  return std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
}

class ClientProcessTest : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = tandem::testing::MakeTempDir("client_process_test");
    render::SequenceOptions so;
    so.camera = render::DefaultCamera().Resized(320, 240);
    so.trajectory.num_frames = 90;
    so.render.num_threads = 1;
    ASSERT_TRUE(render::WriteSequence(dir_ + "/seq", so, 1).ok());
    service::ServerOptions o;
    o.store_dir = dir_ + "/store";
    o.log_events = false;
    server_ = std::make_unique<service::MappingServer>(o);
    ASSERT_TRUE(server_->Start("127.0.0.1:0").ok());
    stub_ = service::testing::Connect(server_->port());
  }
  void TearDown() override {
    server_.reset();
    std::filesystem::remove_all(dir_);
  }

  pid_t Launch(const std::string& name, const std::vector<std::string>& extra = {}) {
    std::vector<std::string> args = {TANDEM_CLIENT_EXE, "--server", "127.0.0.1:" + std::to_string(server_->port()),
                                     "--dataset", dir_ + "/seq", "--send-depth", "--quiet", "--rates-every", "0",
                                     "--out", dir_ + "/" + name + ".traj", "--keyframes-out",
                                     dir_ + "/" + name + ".kf", "--session-file", dir_ + "/" + name + ".session"};
    args.insert(args.end(), extra.begin(), extra.end());
    const std::string log = dir_ + "/" + name + ".log";
    pid_t pid = fork();
    if (pid == 0) {
      FILE* f = std::freopen(log.c_str(), "a", stdout);
      FILE* g = std::freopen((log + ".err").c_str(), "a", stderr);
      (void)f;
      (void)g;
      std::vector<char*> argv;
      for (auto& a : args) argv.push_back(a.data());
      argv.push_back(nullptr);
      execv(argv[0], argv.data());
      _exit(127);
    }
    return pid;
  }
  static int Wait(pid_t pid) {
    int status = 0;
    waitpid(pid, &status, 0);
    return WIFEXITED(status) ? WEXITSTATUS(status) : 128 + WTERMSIG(status);
  }
  std::string Log(const std::string& name) {
    auto text = ReadFile(dir_ + "/" + name + ".log");
    return text.ok() ? *text : "";
  }
  // The session's keyframe ids as the server holds them (LoadSession of an
  // open session with its token only reports them).
  std::vector<uint64_t> ServerKeyframes(const std::string& name, std::string* viewer_token = nullptr,
                                        std::map<uint64_t, v1::KeyframeStatus>* states = nullptr) {
    auto text = ReadFile(dir_ + "/" + name + ".session");
    if (!text.ok()) return {};
    std::istringstream in(*text);
    std::string k, v, id, token;
    while (in >> k >> v) {
      if (k == "session_id") id = v;
      if (k == "token") token = v;
      if (k == "viewer_token" && viewer_token) *viewer_token = v;
    }
    grpc::ClientContext ctx;
    service::testing::SetToken(&ctx, token);
    v1::LoadSessionRequest req;
    req.set_session_id(id);
    v1::OpenSessionResponse resp;
    if (!stub_->LoadSession(&ctx, req, &resp).ok()) return {};
    if (states) {
      for (const v1::KeyframeStatus& k : resp.keyframe_states()) (*states)[k.keyframe_id()] = k;
    }
    return {resp.acknowledged_keyframes().begin(), resp.acknowledged_keyframes().end()};
  }
  std::vector<uint64_t> KeyframesOut(const std::string& name) {
    auto text = ReadFile(dir_ + "/" + name + ".kf");
    std::vector<uint64_t> ids;
    if (!text.ok()) return ids;
    std::istringstream in(*text);
    uint64_t id;
    while (in >> id) ids.push_back(id);
    return ids;
  }

  std::string dir_;
  std::unique_ptr<service::MappingServer> server_;
  std::unique_ptr<v1::Mapping::Stub> stub_;
};

TEST_F(ClientProcessTest, KilledClientResumesItsSessionWithoutLosingKeyframes) {
  pid_t first = Launch("a");
  // Kill it (SIGKILL: no clean-up at all) once the server holds 3 keyframes.
  const auto t0 = std::chrono::steady_clock::now();
  size_t held = 0;
  while (Seconds(t0) < 60) {
    held = ServerKeyframes("a").size();
    if (held >= 3) break;
    std::this_thread::sleep_for(std::chrono::milliseconds(50));
  }
  ASSERT_GE(held, 3u) << Log("a");
  kill(first, SIGKILL);
  EXPECT_EQ(Wait(first), 128 + SIGKILL);
  const size_t before = ServerKeyframes("a").size();

  // The restarted client replays the sequence (offline VO: the same
  // keyframes) and sends only what the server lacks.
  pid_t second = Launch("a");
  ASSERT_EQ(Wait(second), 0) << Log("a");
  const std::string log = Log("a");
  EXPECT_NE(log.find("resumed"), std::string::npos) << log;
  std::smatch m;
  ASSERT_TRUE(std::regex_search(log, m, std::regex(R"(keyframes (\d+) new \+ (\d+) already stored)"))) << log;
  EXPECT_EQ(std::stoul(m[2]), before) << log;
  EXPECT_GT(std::stoul(m[1]), 0u) << log;
  const std::vector<uint64_t> all = KeyframesOut("a");
  const std::vector<uint64_t> stored = ServerKeyframes("a");
  ASSERT_GT(all.size(), before);
  EXPECT_EQ(stored, all) << "server holds " << stored.size() << " keyframes, the VO made " << all.size();
  // Every keyframe got a final map status, also those whose window was in
  // flight when the first client died (fused, or skipped with the reason).
  std::map<uint64_t, v1::KeyframeStatus> states;
  (void)ServerKeyframes("a", nullptr, &states);
  size_t fused = 0, skipped = 0;
  for (uint64_t id : all) {
    auto it = states.find(id);
    ASSERT_NE(it, states.end()) << "keyframe " << id << " has no final status";
    const v1::KeyframeStatus& st = it->second;
    EXPECT_NE(st.code(), v1::KeyframeStatus::CODE_ERROR) << id << ": " << st.message();
    if (st.code() == v1::KeyframeStatus::CODE_SKIPPED) {
      ++skipped;
      EXPECT_FALSE(st.message().empty()) << id;
    }
    fused += st.code() == v1::KeyframeStatus::CODE_FUSED;
  }
  std::printf("%zu keyframes: %zu fused, %zu skipped\n", all.size(), fused, skipped);
  EXPECT_GE(fused, all.size() / 2);
  std::smatch f;
  ASSERT_TRUE(std::regex_search(log, f, std::regex(R"(final status (\d+) of (\d+))"))) << log;
  EXPECT_EQ(f[1], f[2]) << log;
}

TEST_F(ClientProcessTest, ThreeClientsAtOnce) {
  const auto t0 = std::chrono::steady_clock::now();
  std::vector<pid_t> pids;
  for (const char* name : {"c0", "c1", "c2"}) pids.push_back(Launch(name));
  for (size_t i = 0; i < pids.size(); ++i) {
    const std::string name = "c" + std::to_string(i);
    EXPECT_EQ(Wait(pids[i]), 0) << Log(name) << ReadFile(dir_ + "/" + name + ".log.err").value();
  }
  std::printf("three clients finished in %.1f s\n", Seconds(t0));
  std::set<std::string> tokens;
  for (const char* name : {"c0", "c1", "c2"}) {
    std::string viewer;
    const std::vector<uint64_t> stored = ServerKeyframes(name, &viewer);
    tokens.insert(viewer);
    EXPECT_EQ(stored, KeyframesOut(name)) << name;
    EXPECT_GE(stored.size(), 4u) << name;
    const std::string log = Log(name);
    std::smatch m;
    ASSERT_TRUE(std::regex_search(log, m, std::regex(R"(fused (\d+),)"))) << log;
    EXPECT_GE(std::stoul(m[1]), 1u) << log;
    const size_t up = log.find("up ");
    std::printf("%s: %s", name, up == std::string::npos ? log.c_str() : log.substr(up).c_str());
  }
  EXPECT_EQ(tokens.size(), 3u);  // three sessions
  EXPECT_EQ(server_->num_open_sessions(), 3u);
}

}  // namespace
}  // namespace tandem::net
