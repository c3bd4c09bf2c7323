#include "system_test_utils.h"

#include <signal.h>
#include <sys/prctl.h>
#include <sys/wait.h>
#include <unistd.h>

#include <chrono>
#include <cstdio>
#include <fstream>
#include <sstream>
#include <thread>

#include <gtest/gtest.h>

#include "service_test_utils.h"
#include "tandem/common/io.h"
#include "tandem/render/sequence.h"

namespace tandem::system_testing {

ChildProcess::ChildProcess(ChildProcess&& other) noexcept { *this = std::move(other); }

ChildProcess& ChildProcess::operator=(ChildProcess&& other) noexcept {
  std::swap(pid_, other.pid_);
  std::swap(status_, other.status_);
  std::swap(log_base_, other.log_base_);
  return *this;
}

ChildProcess::~ChildProcess() {
  if (pid_ > 0) {
    kill(pid_, SIGKILL);
    waitpid(pid_, nullptr, 0);
  }
}

ChildProcess ChildProcess::Spawn(const std::vector<std::string>& args, const std::string& log_base) {
  ChildProcess p;
  p.log_base_ = log_base;
  // Everything the child needs is made before fork(): it only calls
  // async-signal-safe functions until execv.
  std::vector<std::string> a = args;
  std::vector<char*> argv;
  for (std::string& s : a) argv.push_back(s.data());
  argv.push_back(nullptr);
  const std::string out = log_base + ".out", err = log_base + ".err";
  const pid_t parent = getpid();
  p.pid_ = fork();
  if (p.pid_ == 0) {
    prctl(PR_SET_PDEATHSIG, SIGKILL);
    if (getppid() != parent) _exit(126);
    FILE* f = std::freopen(out.c_str(), "a", stdout);
    FILE* g = std::freopen(err.c_str(), "a", stderr);
    (void)f;
    (void)g;
    execv(argv[0], argv.data());
    _exit(127);
  }
  EXPECT_GT(p.pid_, 0) << "fork failed";
  return p;
}

bool ChildProcess::Running() {
  if (pid_ <= 0) return false;
  int status = 0;
  const pid_t r = waitpid(pid_, &status, WNOHANG);
  if (r == 0) return true;
  status_ = WIFEXITED(status) ? WEXITSTATUS(status) : 128 + WTERMSIG(status);
  pid_ = -1;
  return false;
}

void ChildProcess::Signal(int sig) {
  if (pid_ > 0) kill(pid_, sig);
}

int ChildProcess::Wait(double timeout_s) {
  const auto t0 = std::chrono::steady_clock::now();
  while (Running()) {
    if (std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count() > timeout_s) {
      ADD_FAILURE() << "process " << pid_ << " still running after " << timeout_s << " s; killed\n" << Logs();
      kill(pid_, SIGKILL);
      waitpid(pid_, nullptr, 0);
      pid_ = -1;
      status_ = -1;
      return -1;
    }
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
  }
  return status_;
}

std::string ChildProcess::Out() const {
  auto t = ReadFile(log_base_ + ".out");
  return t.ok() ? *t : "";
}

std::string ChildProcess::Err() const {
  auto t = ReadFile(log_base_ + ".err");
  return t.ok() ? *t : "";
}

std::string ChildProcess::Logs() const {
  return "--- " + log_base_ + ".out:\n" + Out() + "--- " + log_base_ + ".err:\n" + Err();
}

void WriteSequence(const std::string& dir, int frames, uint64_t seed) {
  render::SequenceOptions so;
  so.camera = render::DefaultCamera().Resized(320, 240);
  so.trajectory.num_frames = frames;
  so.render.num_threads = 1;
  const Status st = render::WriteSequence(dir, so, seed);
  ASSERT_TRUE(st.ok()) << st.ToString();
}

SessionFile ReadSessionFile(const std::string& path) {
  SessionFile s;
  auto text = ReadFile(path);
  if (!text.ok()) return s;
  std::istringstream in(*text);
  std::string k, v;
  while (in >> k >> v) {
    if (k == "session_id") s.session_id = v;
    if (k == "token") s.token = v;
    if (k == "viewer_token") s.viewer_token = v;
  }
  return s;
}

ServerSession QuerySession(v1::Mapping::Stub* stub, const SessionFile& session) {
  ServerSession out;
  if (session.session_id.empty()) {
    out.error = "no session file yet";
    return out;
  }
  grpc::ClientContext ctx;
  ctx.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(20));
  service::testing::SetToken(&ctx, session.token);
  v1::LoadSessionRequest req;
  req.set_session_id(session.session_id);
  v1::OpenSessionResponse resp;
  const grpc::Status st = stub->LoadSession(&ctx, req, &resp);
  if (!st.ok()) {
    out.error = st.error_message();
    return out;
  }
  out.ok = true;
  out.acknowledged.assign(resp.acknowledged_keyframes().begin(), resp.acknowledged_keyframes().end());
  for (const v1::KeyframeStatus& k : resp.keyframe_states()) out.states[k.keyframe_id()] = k;
  return out;
}

v1::MeshFile DownloadMesh(v1::Mapping::Stub* stub, const SessionFile& session,
                          v1::DownloadMeshRequest::Format format, std::string* error) {
  grpc::ClientContext ctx;
  ctx.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(30));
  service::testing::SetToken(&ctx, session.viewer_token);
  v1::DownloadMeshRequest req;
  req.set_session_id(session.session_id);
  req.set_format(format);
  v1::MeshFile file;
  const grpc::Status st = stub->DownloadMesh(&ctx, req, &file);
  if (!st.ok()) {
    *error = st.error_message();
    file.Clear();
  }
  return file;
}

std::vector<uint64_t> ReadIds(const std::string& path) {
  std::vector<uint64_t> ids;
  std::ifstream in(path);
  uint64_t id;
  while (in >> id) ids.push_back(id);
  return ids;
}

ObjCounts CountObj(const std::string& path) {
  ObjCounts c;
  std::ifstream in(path);
  std::string line;
  while (std::getline(in, line)) {
    if (line.rfind("v ", 0) == 0) ++c.vertices;
    if (line.rfind("f ", 0) == 0) ++c.faces;
  }
  return c;
}

}  // namespace tandem::system_testing
