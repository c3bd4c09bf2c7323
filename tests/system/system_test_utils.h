// Shared pieces of the system tests: the project's commands run as child
// processes (tandem_client, tandem_viewer; the server through
// service::testing::LaunchServer), a rendered sequence on disk, and what the
// server holds for a session a client process wrote to its --session-file.
#pragma once

#include <sys/types.h>

#include <chrono>
#include <map>
#include <string>
#include <vector>

#include "tandem/common/mesh.h"
#include "tandem/v1/mapping.grpc.pb.h"

namespace tandem::system_testing {

/// Seconds since t0 (steady clock).
inline double Seconds(std::chrono::steady_clock::time_point t0) {
  return std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
}

/// A child process whose stdout and stderr go to files.
class ChildProcess {
 public:
  ChildProcess() = default;
  ChildProcess(ChildProcess&& other) noexcept;
  ChildProcess& operator=(ChildProcess&& other) noexcept;
  ChildProcess(const ChildProcess&) = delete;
  ChildProcess& operator=(const ChildProcess&) = delete;
  /// Kills (SIGKILL) a process still running: a failed test leaves none.
  ~ChildProcess();

  /// Starts args[0] with args; stdout to `log_base`.out, stderr to
  /// `log_base`.err (appended). The child dies with the test process.
  static ChildProcess Spawn(const std::vector<std::string>& args, const std::string& log_base);

  pid_t pid() const { return pid_; }
  bool Running();
  void Signal(int sig);
  /// Waits up to `timeout_s` for the exit: its exit code, 128 + the signal
  /// that ended it, or -1 when it was still running (it is then killed).
  int Wait(double timeout_s);
  std::string Out() const;
  std::string Err() const;
  /// Both, for failure messages.
  std::string Logs() const;

 private:
  pid_t pid_ = -1;
  int status_ = -1;  // exit code once reaped
  std::string log_base_;
};

/// Writes the renderer's synthetic sequence (320x240, `frames` frames).
void WriteSequence(const std::string& dir, int frames, uint64_t seed = 1);

/// The lines of a tandem_client --session-file.
struct SessionFile {
  std::string session_id, token, viewer_token;
};
SessionFile ReadSessionFile(const std::string& path);

/// What the server holds for an open session (LoadSession of an open
/// session with its read-write token reports it; nothing changes).
struct ServerSession {
  bool ok = false;
  std::string error;
  std::vector<uint64_t> acknowledged;
  std::map<uint64_t, v1::KeyframeStatus> states;
};
ServerSession QuerySession(v1::Mapping::Stub* stub, const SessionFile& session);

/// DownloadMesh in `format`; empty data (and `error`) on failure.
v1::MeshFile DownloadMesh(v1::Mapping::Stub* stub, const SessionFile& session,
                          v1::DownloadMeshRequest::Format format, std::string* error);

/// Ids, one per line (tandem_client --keyframes-out).
std::vector<uint64_t> ReadIds(const std::string& path);

/// Vertex and face counts of a Wavefront OBJ ("v" and "f" lines).
struct ObjCounts {
  size_t vertices = 0, faces = 0;
};
ObjCounts CountObj(const std::string& path);

}  // namespace tandem::system_testing
