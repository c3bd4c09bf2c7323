// Shared pieces of the service tests: a rendered sequence, wire messages
// built from it, and a small synchronous client of the real server.
#pragma once

#include <chrono>
#include <condition_variable>
#include <map>
#include <memory>
#include <mutex>
#include <optional>
#include <string>
#include <vector>

#include <grpcpp/grpcpp.h>

#include "tandem/render/renderer.h"
#include "tandem/render/scene.h"
#include "tandem/service/session.h"
#include "tandem/v1/mapping.grpc.pb.h"

namespace tandem::service::testing {

/// A generated scene with a trajectory rendered at 320x240.
struct Sequence {
  std::unique_ptr<render::Scene> scene;
  PinholeCamera camera;
  std::vector<SE3> poses;
  std::vector<render::RenderedFrame> frames;
};
/// `num_keyframes` frames, every `stride`-th of the default trajectory.
Sequence MakeSequence(uint64_t seed, int num_keyframes, int stride = 4);

v1::CameraIntrinsics CameraProto(const PinholeCamera& K);
/// A keyframe message (JPEG image, 16-bit sensor depth at scale 5000).
v1::ClientMessage KeyframeMessage(const Sequence& seq, size_t i, uint64_t id, bool with_depth = true);
/// A window of the keyframes [first, last] of the sequence (ids = index + 1).
v1::ClientMessage WindowMessage(const Sequence& seq, size_t first, size_t last);
/// The usual client stream: keyframe, window (up to 7 members), and
/// marginalisation of the member that left, for every keyframe.
std::vector<v1::ClientMessage> SessionMessages(const Sequence& seq);

std::unique_ptr<v1::Mapping::Stub> Connect(int port);
void SetToken(grpc::ClientContext* ctx, const std::string& token);

/// What one Track stream got back.
struct TrackResult {
  grpc::Status status;
  std::vector<v1::KeyframeStatus> statuses;
  std::vector<v1::RenderedDepth> depths;
  /// Status for keyframe id (the last one received), or nullptr.
  const v1::KeyframeStatus* Last(uint64_t id, v1::KeyframeStatus::Code code) const;
};
using TrackStream = grpc::ClientReaderWriter<v1::ClientMessage, v1::ServerMessage>;
/// Opens a Track stream on `ctx` (with `token`, unless empty) and writes the
/// first message naming `session_id` (unless empty); *first_written says
/// whether that write went through (true when there was none).
std::unique_ptr<TrackStream> OpenTrack(v1::Mapping::Stub* stub, grpc::ClientContext* ctx,
                                       const std::string& session_id, const std::string& token, bool* first_written);

/// Opens a Track stream, sends a first message naming `session_id` (unless
/// it is empty), then `messages`, half-closes and reads until the end.
/// `paced`: after each window, waits for its map work's answer (a client
/// slower than the server, so that no window is skipped).
TrackResult RunTrack(v1::Mapping::Stub* stub, const std::string& session_id, const std::string& token,
                     const std::vector<v1::ClientMessage>& messages, bool paced = false);

/// Holds the first map job of a server's sessions inside
/// MapDefaults::depth_observer (after its fusion, on the scheduler worker)
/// until Open(): the session's lane stays busy, so its ordered queue fills
/// deterministically (SchedulerOptions::max_ordered_per_lane). Records when
/// each keyframe's depth was fused. Opens when destroyed; the observer may
/// outlive it.
class MapJobGate {
 public:
  using Clock = std::chrono::steady_clock;
  DepthObserver Observer() const {
    return [state = state_](const std::string&, uint64_t keyframe_id, const DepthMap&, const PinholeCamera&,
                            const SE3&) {
      std::unique_lock<std::mutex> lock(state->mutex);
      state->fused_at[keyframe_id] = Clock::now();
      if (state->held_once) return;
      state->held_once = state->holding = true;
      state->cv.notify_all();
      state->cv.wait(lock, [&] { return state->open; });
      state->holding = false;
    };
  }
  /// True once a map job is held (false after timeout_s).
  bool WaitHeld(double timeout_s) {
    std::unique_lock<std::mutex> lock(state_->mutex);
    return state_->cv.wait_for(lock, std::chrono::duration<double>(timeout_s), [&] { return state_->holding; });
  }
  void Open() {
    std::lock_guard<std::mutex> lock(state_->mutex);
    state_->open = true;
    state_->cv.notify_all();
  }
  std::optional<Clock::time_point> FusedAt(uint64_t keyframe_id) const {
    std::lock_guard<std::mutex> lock(state_->mutex);
    auto it = state_->fused_at.find(keyframe_id);
    if (it == state_->fused_at.end()) return std::nullopt;
    return it->second;
  }
  ~MapJobGate() { Open(); }

 private:
  struct State {
    std::mutex mutex;
    std::condition_variable cv;
    bool held_once = false, holding = false, open = false;
    std::map<uint64_t, Clock::time_point> fused_at;
  };
  std::shared_ptr<State> state_ = std::make_shared<State>();
};

/// The full mesh as a viewer gets it: SubscribeMesh snapshot, block index ->
/// Draco bytes, plus the generation reached.
struct Snapshot {
  grpc::Status status;
  std::map<std::tuple<int, int, int>, std::string> blocks;
  uint64_t generation = 0;
  size_t messages = 0;
};
Snapshot TakeSnapshot(v1::Mapping::Stub* stub, const std::string& session_id, const std::string& token);

/// DescribeSession with `token`; a failed call is a test failure (and an empty info).
v1::SessionInfo DescribeSession(v1::Mapping::Stub* stub, const std::string& session_id, const std::string& token);
/// CloseSession with `token` (none when empty); `resp`, if given, gets the answer.
grpc::Status CloseSession(v1::Mapping::Stub* stub, const std::string& session_id, const std::string& token,
                          bool discard = false, v1::CloseSessionResponse* resp = nullptr);
/// The joined decoded mesh of a snapshot.
TriangleMesh DecodeSnapshot(const Snapshot& snapshot, double voxel_size);

/// A tandem_server process started by LaunchServer.
struct ServerProcess {
  int pid = -1;
  int port = 0;          ///< 0: it did not start (see the log)
  std::string log_path;  ///< its stderr
  std::string Log() const;
  bool Alive() const;    ///< still running (not crashed)
  /// SIGTERM, then waits: its exit code (-1 if it died of a signal).
  int Terminate();
};
/// Starts `exe` --listen 127.0.0.1:0 --store `store` with `config_yaml`
/// written to store/../<name>.yaml (when not empty), then `extra_args`, and
/// reads the port it prints (up to 30 s).
ServerProcess LaunchServer(const std::string& exe, const std::string& store, const std::string& config_yaml,
                           const std::vector<std::string>& extra_args = {});

/// A channel to a TLS port: `ca_pem` the CA, optional client pair.
std::unique_ptr<v1::Mapping::Stub> ConnectTls(int port, const std::string& ca_pem, const std::string& cert_pem = "",
                                              const std::string& key_pem = "");

/// Test certificates made with the openssl command at test time.
struct TestPki {
  std::string dir;
  std::string ca_cert, server_cert, server_key;  ///< paths: CA, server (CN localhost, SAN 127.0.0.1 + localhost)
  std::string other_ca_cert;                     ///< a CA that signed nothing here
  std::string client_cert, client_key;           ///< a client certificate signed by ca_cert
};
/// Empty dir (and *why) when the openssl command is missing or fails.
TestPki MakeTestPki(const std::string& dir, std::string* why);

}  // namespace tandem::service::testing
