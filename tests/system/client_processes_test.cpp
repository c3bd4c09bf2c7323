// tandem_client processes against a tandem_server process on loopback:
// three clients at once, a client killed (SIGKILL) mid-sequence and
// restarted that resumes its session without losing a keyframe, and the
// client's live-rates line.
#include <signal.h>

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <filesystem>
#include <regex>
#include <set>
#include <thread>

#include <gtest/gtest.h>

#include "service_test_utils.h"
#include "system_test_utils.h"
#include "tandem/common/io.h"
#include "test_utils.h"

namespace tandem::system_testing {
namespace {

class ClientProcessesTest : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = tandem::testing::MakeTempDir("client_processes_test");
    WriteSequence(dir_ + "/seq", 90);
    server_ = service::testing::LaunchServer(TANDEM_SERVER_EXE, dir_ + "/store",
                                             "depth_source: sensor\nlog_events: false\nmap:\n  device: cpu\n");
    ASSERT_GT(server_.port, 0) << "tandem_server did not start: " << server_.Log();
    stub_ = service::testing::Connect(server_.port);
  }
  void TearDown() override {
    stub_.reset();
    if (server_.pid > 0) {
      EXPECT_EQ(server_.Terminate(), 0) << server_.Log();
    }
    (void)tandem::RemoveTree(dir_);
  }

  ChildProcess Client(const std::string& name, const std::vector<std::string>& extra = {}) {
    std::vector<std::string> args = {TANDEM_CLIENT_EXE, "--server", "127.0.0.1:" + std::to_string(server_.port),
                                     "--dataset", dir_ + "/seq", "--send-depth", "--quiet",
                                     "--out", dir_ + "/" + name + ".traj", "--keyframes-out", dir_ + "/" + name + ".kf",
                                     "--session-file", dir_ + "/" + name + ".session"};
    if (std::find(extra.begin(), extra.end(), "--rates-every") == extra.end()) {
      args.insert(args.end(), {"--rates-every", "0"});
    }
    args.insert(args.end(), extra.begin(), extra.end());
    return ChildProcess::Spawn(args, dir_ + "/" + name);
  }
  SessionFile Session(const std::string& name) { return ReadSessionFile(dir_ + "/" + name + ".session"); }
  std::vector<uint64_t> KeyframesOut(const std::string& name) { return ReadIds(dir_ + "/" + name + ".kf"); }

  std::string dir_;
  service::testing::ServerProcess server_;
  std::unique_ptr<v1::Mapping::Stub> stub_;
};

TEST_F(ClientProcessesTest, ThreeClientProcessesAtOnce) {
  const auto t0 = std::chrono::steady_clock::now();
  std::vector<ChildProcess> clients;
  for (const char* name : {"c0", "c1", "c2"}) clients.push_back(Client(name));
  for (size_t i = 0; i < clients.size(); ++i) EXPECT_EQ(clients[i].Wait(100), 0) << clients[i].Logs();
  std::printf("three client processes finished in %.1f s\n", Seconds(t0));
  std::set<std::string> ids;
  for (size_t i = 0; i < clients.size(); ++i) {
    const std::string name = "c" + std::to_string(i);
    const SessionFile s = Session(name);
    ids.insert(s.session_id);
    const ServerSession held = QuerySession(stub_.get(), s);
    ASSERT_TRUE(held.ok) << name << ": " << held.error;
    // The server holds exactly the keyframes this client's VO made, each
    // with a final status, and fused some of them.
    const std::vector<uint64_t> made = KeyframesOut(name);
    EXPECT_GE(made.size(), 4u) << name;
    EXPECT_EQ(held.acknowledged, made) << name;
    size_t fused = 0;
    for (uint64_t id : made) {
      auto it = held.states.find(id);
      ASSERT_NE(it, held.states.end()) << name << ": keyframe " << id << " has no final status";
      EXPECT_NE(it->second.code(), v1::KeyframeStatus::CODE_ERROR) << it->second.message();
      fused += it->second.code() == v1::KeyframeStatus::CODE_FUSED;
    }
    EXPECT_GE(fused, 1u) << name;
    std::string error;
    const v1::MeshFile mesh = DownloadMesh(stub_.get(), s, v1::DownloadMeshRequest::FORMAT_DRACO, &error);
    EXPECT_GT(mesh.triangles(), 100u) << name << ": " << error;
    const std::string out = clients[i].Out();
    std::smatch m;
    ASSERT_TRUE(std::regex_search(out, m, std::regex(R"(final status (\d+) of (\d+))"))) << out;
    EXPECT_EQ(m[1], m[2]) << out;
    std::printf("%s: %zu keyframes, %zu fused, %llu triangles\n", name.c_str(), made.size(), fused,
                static_cast<unsigned long long>(mesh.triangles()));
  }
  EXPECT_EQ(ids.size(), 3u);  // three sessions
  grpc::ClientContext ctx;
  v1::ListSessionsResponse list;
  ASSERT_TRUE(stub_->ListSessions(&ctx, {}, &list).ok());
  size_t open = 0;
  for (const auto& s : list.sessions()) open += ids.count(s.session_id()) && s.state() != v1::SessionInfo::STATE_SAVED;
  EXPECT_EQ(open, 3u);  // all three still open (idle now)
}

TEST_F(ClientProcessesTest, KilledClientProcessResumesItsSessionWithoutLosingKeyframes) {
  ChildProcess first = Client("a");
  // SIGKILL (no clean-up at all) once the server holds 3 keyframes.
  const auto t0 = std::chrono::steady_clock::now();
  size_t held = 0;
  while (Seconds(t0) < 60 && first.Running()) {
    held = QuerySession(stub_.get(), Session("a")).acknowledged.size();
    if (held >= 3) break;
    std::this_thread::sleep_for(std::chrono::milliseconds(30));
  }
  ASSERT_GE(held, 3u) << first.Logs();
  first.Signal(SIGKILL);
  EXPECT_EQ(first.Wait(20), 128 + SIGKILL);
  const size_t before = QuerySession(stub_.get(), Session("a")).acknowledged.size();
  const std::string session_id = Session("a").session_id;

  // The restarted client replays the sequence (offline VO: the same
  // keyframes) and sends only what the server lacks.
  ChildProcess second = Client("a");
  ASSERT_EQ(second.Wait(90), 0) << second.Logs();
  const std::string out = second.Out();
  EXPECT_NE(out.find("session " + session_id + " resumed"), std::string::npos) << out;
  std::smatch m;
  ASSERT_TRUE(std::regex_search(out, m, std::regex(R"(keyframes (\d+) new \+ (\d+) already stored)"))) << out;
  EXPECT_EQ(std::stoul(m[2]), before) << out;
  EXPECT_GT(std::stoul(m[1]), 0u) << out;
  const std::vector<uint64_t> all = KeyframesOut("a");
  const ServerSession stored = QuerySession(stub_.get(), Session("a"));
  ASSERT_TRUE(stored.ok) << stored.error;
  ASSERT_GT(all.size(), before);
  EXPECT_EQ(stored.acknowledged, all) << "server holds " << stored.acknowledged.size() << " keyframes, the VO made "
                                      << all.size();
  // Every keyframe has a final map status on the server, also those whose
  // window was in flight when the first client died.
  size_t fused = 0, skipped = 0;
  for (uint64_t id : all) {
    auto it = stored.states.find(id);
    ASSERT_NE(it, stored.states.end()) << "keyframe " << id << " has no final status";
    const v1::KeyframeStatus& st = it->second;
    EXPECT_NE(st.code(), v1::KeyframeStatus::CODE_ERROR) << id << ": " << st.message();
    if (st.code() == v1::KeyframeStatus::CODE_SKIPPED) {
      ++skipped;
      EXPECT_FALSE(st.message().empty()) << id;
    }
    fused += st.code() == v1::KeyframeStatus::CODE_FUSED;
  }
  std::printf("killed at %zu keyframes; %zu keyframes in all: %zu fused, %zu skipped\n", before, all.size(), fused,
              skipped);
  EXPECT_GE(fused, all.size() / 2);
  std::string error;
  const v1::MeshFile mesh = DownloadMesh(stub_.get(), Session("a"), v1::DownloadMeshRequest::FORMAT_DRACO, &error);
  EXPECT_GT(mesh.triangles(), 1000u) << error;
  ASSERT_TRUE(std::regex_search(out, m, std::regex(R"(final status (\d+) of (\d+))"))) << out;
  EXPECT_EQ(m[1], m[2]) << out;
  EXPECT_EQ(std::stoul(m[2]), all.size()) << out;
}

TEST_F(ClientProcessesTest, ClientPrintsLiveRates) {
  ChildProcess c = Client("r", {"--rates-every", "0.1"});
  ASSERT_EQ(c.Wait(90), 0) << c.Logs();
  const std::string err = c.Err();
  // [   0.4s]  21.3 frames/s   2.5 keyframes/s  depth rtt   120 ms (mean   110 ms)  up 1.2 MB/s  down 300 kB/s
  //   acked 3/4  fused 2  connected
  const std::regex line(
      R"(\[ *([0-9.]+)s\] +([0-9.]+) frames/s +([0-9.]+) keyframes/s +depth rtt +([0-9]+) ms \(mean +([0-9]+)\) +)"
      R"(up ([0-9.]+ ?[kMG]?i?B)/s +down ([0-9.]+ ?[kMG]?i?B)/s +acked (\d+)/(\d+) +fused (\d+) +(connected|DISCONNECTED))");
  size_t lines = 0;
  double last_t = 0, max_fps = 0;
  unsigned long max_acked = 0, max_fused = 0;
  bool any_up = false;
  for (auto it = std::sregex_iterator(err.begin(), err.end(), line); it != std::sregex_iterator(); ++it) {
    const std::smatch& m = *it;
    ++lines;
    const double t = std::stod(m[1]);
    EXPECT_GT(t, last_t);
    last_t = t;
    max_fps = std::max(max_fps, std::stod(m[2]));
    EXPECT_LE(std::stoul(m[8]), std::stoul(m[9]));  // acknowledged <= sent
    max_acked = std::max(max_acked, std::stoul(m[8]));
    max_fused = std::max(max_fused, std::stoul(m[10]));
    any_up |= std::stod(m[6]) > 0;
    EXPECT_EQ(m[11], "connected") << m[0];
  }
  EXPECT_GE(lines, 2u) << err;
  EXPECT_GT(max_fps, 0.0) << err;
  EXPECT_TRUE(any_up) << err;
  EXPECT_GE(max_acked, 1u) << err;
  std::printf("%zu rate lines; max %.1f frames/s, %lu acknowledged, %lu fused\n", lines, max_fps, max_acked,
              max_fused);
}

}  // namespace
}  // namespace tandem::system_testing
