#include "tandem/service/mapping_server.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <condition_variable>
#include <cstdio>
#include <cstdlib>
#include <deque>
#include <filesystem>
#include <map>
#include <mutex>
#include <optional>
#include <set>
#include <thread>

#include <grpcpp/ext/proto_server_reflection_plugin.h>
#include <grpcpp/grpcpp.h>
#include <grpcpp/health_check_service_interface.h>

#include "mesh_files.h"
#include "tandem/common/io.h"
#include "tandem/service/wire.h"
#include "tandem/v1/mapping.grpc.pb.h"

namespace tandem::service {
namespace fs = std::filesystem;

namespace {

constexpr char kTokenKey[] = "tandem-session-token";
constexpr uint32_t kProtocolVersion = 1;

grpc::Status Err(grpc::StatusCode code, std::string message) { return grpc::Status(code, std::move(message)); }

bool ConstantTimeEquals(const std::string& a, const std::string& b) {
  if (a.size() != b.size()) return false;
  unsigned char diff = 0;
  for (size_t i = 0; i < a.size(); ++i) diff |= static_cast<unsigned char>(a[i] ^ b[i]);
  return diff == 0;
}

bool ValidSessionId(const std::string& id) { return IsValidSessionId(id); }

v1::ServerMessage StatusMessage(uint64_t id, v1::KeyframeStatus::Code code, const grpc::Status& error = grpc::Status::OK,
                                const std::string& message = "", double retry_after_s = 0) {
  v1::ServerMessage m;
  v1::KeyframeStatus* s = m.mutable_status();
  s->set_keyframe_id(id);
  s->set_code(code);
  if (!error.ok()) {
    s->set_error_code(int(error.error_code()));
    s->set_message(error.error_message());
    s->set_retry_after_s(retry_after_s);
  } else {
    s->set_message(message);
  }
  return m;
}

// The id a refusal of a whole message names (mapping.proto's Track rules):
// a keyframe's id, a window's reference (second-newest member; a single
// member is its own), a marginalisation notice's first id; 0 when empty.
uint64_t RefusedMessageId(const v1::ClientMessage& m) {
  if (m.has_keyframe()) return m.keyframe().id();
  if (m.has_window()) {
    const int n = m.window().members_size();
    return n == 0 ? 0 : m.window().members(n >= 2 ? n - 2 : 0).keyframe_id();
  }
  if (m.has_marginalized() && m.marginalized().keyframe_ids_size() > 0) return m.marginalized().keyframe_ids(0);
  return 0;
}

// retry_after_s for a message that found its session's work queue full:
// what usually holds the queue is a map job, so about one map job of this
// session (its mean so far), within [0.05, 5] s; 0.1 s before any ran.
double QueueFullRetryAfterS(const Session& s) {
  const StageTotals t = s.stage_totals();
  if (t.map_jobs == 0) return 0.1;
  return std::clamp(t.map_job_ms / double(t.map_jobs) / 1e3, 0.05, 5.0);
}

}  // namespace

Status ServerTlsOptions::Validate() const {
  if (cert_file.empty() != key_file.empty()) return InvalidArgument("tls: cert_file and key_file go together");
  if (!client_ca_file.empty() && cert_file.empty()) {
    return InvalidArgument("tls.client_ca_file needs tls.cert_file and tls.key_file (the server's own certificate)");
  }
  return Status::Ok();
}

namespace {
// A PEM file's text; the error names the option and the file.
StatusOr<std::string> ReadPem(const std::string& path, const char* option, const char* what) {
  auto text = ReadFile(path);
  if (!text.ok()) return InvalidArgument(std::string(option) + ": cannot read " + path + ": " + text.status().message());
  if (text->find("-----BEGIN ") == std::string::npos || text->find(what) == std::string::npos) {
    return InvalidArgument(std::string(option) + ": " + path + " is not a PEM file holding " + what);
  }
  return text;
}

StatusOr<std::shared_ptr<grpc::ServerCredentials>> MakeServerCredentials(const ServerTlsOptions& tls) {
  if (!tls.enabled()) return grpc::InsecureServerCredentials();
  TANDEM_ASSIGN_OR_RETURN(std::string cert, ReadPem(tls.cert_file, "tls.cert_file", "CERTIFICATE"));
  TANDEM_ASSIGN_OR_RETURN(std::string key, ReadPem(tls.key_file, "tls.key_file", "PRIVATE KEY"));
  grpc::SslServerCredentialsOptions o(GRPC_SSL_DONT_REQUEST_CLIENT_CERTIFICATE);
  if (!tls.client_ca_file.empty()) {
    TANDEM_ASSIGN_OR_RETURN(o.pem_root_certs, ReadPem(tls.client_ca_file, "tls.client_ca_file", "CERTIFICATE"));
    o.client_certificate_request = GRPC_SSL_REQUEST_AND_REQUIRE_CLIENT_CERTIFICATE_AND_VERIFY;
  }
  o.pem_key_cert_pairs.push_back({key, cert});
  return grpc::SslServerCredentials(o);
}
}  // namespace

Status ServerOptions::Validate() const {
  if (store_dir.empty()) return InvalidArgument("store_dir is required");
  if (max_sessions < 1) return InvalidArgument("max_sessions must be >= 1");
  if (!(idle_timeout_s > 0)) return InvalidArgument("idle_timeout_s must be > 0");
  if (max_receive_message_bytes < 1024) return InvalidArgument("max_receive_message_bytes must be >= 1024");
  if (mesh_batch_bytes < 1024) return InvalidArgument("mesh_batch_bytes must be >= 1024");
  if (max_keyframes_in_flight < 1) return InvalidArgument("max_keyframes_in_flight must be >= 1");
  for (size_t i = 0; i < gpus.size(); ++i) {
    if (gpus[i] < 0) return InvalidArgument("gpus: " + std::to_string(gpus[i]) + " is not a CUDA device index (>= 0)");
    for (size_t j = 0; j < i; ++j) {
      if (gpus[j] == gpus[i]) return InvalidArgument("gpus: device " + std::to_string(gpus[i]) + " is listed twice");
    }
  }
  if (gpu_memory_limit_mib < 0) return InvalidArgument("gpu_memory_limit_mib must be >= 0 (0 = no limit)");
  if (gpu_memory_limit_mib > 0 && session.max_blocks <= 0) {
    return InvalidArgument("gpu_memory_limit_mib needs session.max_blocks > 0: a session's GPU memory is accounted "
                           "from its block budget");
  }
  TANDEM_RETURN_IF_ERROR(tls.Validate());
  TANDEM_RETURN_IF_ERROR(scheduler.Validate());
  TANDEM_RETURN_IF_ERROR(session.Validate());
  return map.Validate();
}

// =================================================================== Impl ===

class TrackReactor;
// What a Track stream's jobs (and the close of its session) hold: they reach
// the reactor only through this, under its lock; null once it is done.
struct TrackLink {
  std::mutex mutex;
  TrackReactor* reactor = nullptr;
};

class MappingServer::Impl final : public v1::Mapping::CallbackService {
 public:
  enum class Access { kReadWrite, kViewer };

  explicit Impl(ServerOptions options) : opt_(std::move(options)) {}

  template <typename... Args>
  void Log(const char* fmt, Args... args) {
    if (!opt_.log_events) return;
    char buf[512];
    std::snprintf(buf, sizeof buf, fmt, args...);
    std::fprintf(stderr, "tandem_server: %s\n", buf);
  }

  Status Start(const std::string& address);
  void Shutdown();
  void Wait() {
    std::unique_lock<std::mutex> lock(mutex_);
    shutdown_cv_.wait(lock, [&] { return shut_down_; });
  }

  // ---- unary RPCs ----
  grpc::ServerUnaryReactor* OpenSession(grpc::CallbackServerContext* ctx, const v1::OpenSessionRequest* req,
                                        v1::OpenSessionResponse* resp) override;
  grpc::ServerUnaryReactor* ListSessions(grpc::CallbackServerContext* ctx, const v1::ListSessionsRequest* req,
                                         v1::ListSessionsResponse* resp) override;
  grpc::ServerUnaryReactor* DescribeSession(grpc::CallbackServerContext* ctx, const v1::SessionRef* req,
                                            v1::SessionInfo* resp) override;
  grpc::ServerUnaryReactor* CloseSession(grpc::CallbackServerContext* ctx, const v1::CloseSessionRequest* req,
                                         v1::CloseSessionResponse* resp) override;
  grpc::ServerUnaryReactor* SaveSession(grpc::CallbackServerContext* ctx, const v1::SessionRef* req,
                                        v1::SaveSessionResponse* resp) override;
  grpc::ServerUnaryReactor* LoadSession(grpc::CallbackServerContext* ctx, const v1::LoadSessionRequest* req,
                                        v1::OpenSessionResponse* resp) override;
  grpc::ServerUnaryReactor* DownloadMesh(grpc::CallbackServerContext* ctx, const v1::DownloadMeshRequest* req,
                                         v1::MeshFile* resp) override;
  // ---- streams ----
  grpc::ServerBidiReactor<v1::ClientMessage, v1::ServerMessage>* Track(grpc::CallbackServerContext* ctx) override;
  grpc::ServerWriteReactor<v1::MeshUpdate>* SubscribeMesh(grpc::CallbackServerContext* ctx,
                                                          const v1::SubscribeMeshRequest* req) override;

  grpc::Status Authorize(grpc::CallbackServerContext* ctx, const std::string& id, Access need,
                         std::shared_ptr<Session>* out);
  std::string SessionDir(const std::string& id) const { return (fs::path(opt_.store_dir) / id).string(); }

  // Runs `work` as an ordered job of the session's lane and finishes the
  // unary call with its status.
  grpc::ServerUnaryReactor* OnLane(grpc::CallbackServerContext* ctx, const std::shared_ptr<Session>& s,
                                   std::function<grpc::Status()> work);
  // Saves (unless discard) and forgets a session that was already taken out
  // of sessions_; runs on its lane. Returns the saved path or "".
  // Ends the session's open Track streams (expired: it was idle, else
  // closed by CloseSession) with the status a new Track call now gets.
  StatusOr<std::string> SaveAndRetire(const std::shared_ptr<Session>& s, bool save, const char* why,
                                      bool expired = false);
  // Lists a Track stream's link as one of the open session `s`'s (its close
  // ends the stream); the closed session's status when `s` is no longer open.
  grpc::Status RegisterTrack(const std::shared_ptr<Session>& s, const std::shared_ptr<TrackLink>& link);
  // Ends every Track stream registered on `s` with `status` (not under mutex_).
  void EndTrackStreams(const Session* s, const grpc::Status& status);
  // Saves and lists the session as saved; with `listing`, fills that instead
  // for the caller to list (once the session is retired).
  StatusOr<uint64_t> SaveNow(const std::shared_ptr<Session>& s, v1::SessionInfo* listing = nullptr);
  // Connects opt_.mesh_observer to a new or loaded session (before it runs work).
  void ObserveMesh(const std::shared_ptr<Session>& s);
  void HousekeepingLoop();
  void ScanStore();
  // Which GPUs sessions go to, their MVS engines and the placer (at Start);
  // returns a line for the log.
  StatusOr<std::string> PreparePlacement();
  // Places a session by its map options and camera (OpenSession, LoadSession).
  SessionPlacer Placer();
  // "cuda:0 2 sessions 812.0 MiB, ..." for logs.
  std::string LoadsText() const;
  size_t num_open() const {
    std::lock_guard<std::mutex> lock(mutex_);
    return sessions_.size();
  }

  ServerOptions opt_;
  std::unique_ptr<Scheduler> scheduler_;
  std::unique_ptr<grpc::Server> server_;
  int port_ = 0;
  std::string pipeline_description_;
  Scheduler::LaneId server_lane_ = 0;  // LoadSession work
  // Placement (placement.h), fixed at Start.
  std::unique_ptr<DevicePlacer> placer_;
  std::map<int, std::shared_ptr<MvsEngine>> gpu_engines_;  // CVA-MVSNet per GPU (MVS on CUDA)
  bool map_on_gpu_ = false, mvs_on_gpu_ = false;
  uint64_t mvs_feature_bytes_ = 0;  // one keyframe's features on a GPU (MvsEngine::feature_bytes)

  mutable std::mutex mutex_;
  std::map<std::string, std::shared_ptr<Session>> sessions_;
  std::set<std::string> busy_;                  // being loaded or retired
  std::map<std::string, v1::SessionInfo> saved_;  // on disk
  // Track streams attached to each open session (by object: a closed id can
  // be loaded again while its old object retires); the close ends them.
  std::map<const Session*, std::vector<std::weak_ptr<TrackLink>>> track_links_;
  std::thread housekeeping_;
  std::condition_variable housekeeping_cv_, shutdown_cv_;
  bool stopping_ = false, shut_down_ = false, started_ = false;

  friend class TrackReactor;
  friend class MeshReactor;
};

// ============================================================ Track stream ===

class TrackReactor final : public grpc::ServerBidiReactor<v1::ClientMessage, v1::ServerMessage> {
 public:
  using Link = TrackLink;

  TrackReactor(MappingServer::Impl* impl, grpc::CallbackServerContext* ctx)
      : impl_(impl), ctx_(ctx), link_(std::make_shared<Link>()) {
    link_->reactor = this;
    std::lock_guard<std::mutex> lock(link_->mutex);
    StartRead(&in_);
  }

  static void Send(const std::shared_ptr<Link>& link, v1::ServerMessage msg) {
    std::lock_guard<std::mutex> lock(link->mutex);
    TrackReactor* r = link->reactor;
    if (r == nullptr || r->finished_ || r->cancelled_ || r->pending_finish_) return;
    r->out_.push_back(std::move(msg));
    r->PumpLocked();
  }
  // An ingest job ended: resume reading if paused, maybe finish.
  static void IngestDone(const std::shared_ptr<Link>& link) {
    std::lock_guard<std::mutex> lock(link->mutex);
    TrackReactor* r = link->reactor;
    if (r == nullptr) return;
    --r->ingest_in_flight_;
    if (r->read_paused_ && !r->finished_ && !r->half_closed_ && !r->session_gone_ && !r->pending_finish_) {
      r->read_paused_ = false;
      r->StartRead(&r->in_);
    }
    r->MaybeFinishLocked();
  }
  static bool AddMapWork(const std::shared_ptr<Link>& link) {
    std::lock_guard<std::mutex> lock(link->mutex);
    if (link->reactor == nullptr) return false;
    ++link->reactor->map_in_flight_;
    return true;
  }
  // The session was closed or expired: the stream ends with `status` now
  // (after the write in flight, if any). Any thread; never blocks on gRPC.
  static void EndForClose(const std::shared_ptr<Link>& link, const grpc::Status& status) {
    std::lock_guard<std::mutex> lock(link->mutex);
    TrackReactor* r = link->reactor;
    if (r == nullptr || r->finished_) return;
    r->FinishLocked(status);
  }
  static void MapDone(const std::shared_ptr<Link>& link) {
    std::lock_guard<std::mutex> lock(link->mutex);
    TrackReactor* r = link->reactor;
    if (r == nullptr) return;
    --r->map_in_flight_;
    r->MaybeFinishLocked();
  }

  void OnReadDone(bool ok) override {
    std::lock_guard<std::mutex> lock(link_->mutex);
    if (finished_) return;
    if (pending_finish_) {  // ending (e.g. its session closed): read no more
      if (!ok) half_closed_ = true;
      return;
    }
    if (!ok) {
      half_closed_ = true;
      MaybeFinishLocked();
      return;
    }
    if (!session_) {
      AttachLocked();
      return;
    }
    if (!in_.session_id().empty() && in_.session_id() != session_->id()) {
      FinishLocked(Err(grpc::StatusCode::INVALID_ARGUMENT, "all messages of a Track stream must be for session " +
                                                               session_->id()));
      return;
    }
    session_->Touch();
    auto msg = std::make_shared<v1::ClientMessage>(std::move(in_));
    in_.Clear();
    const size_t bytes = msg->ByteSizeLong();
    MappingServer::Impl* impl = impl_;
    std::shared_ptr<Session> session = session_;
    std::shared_ptr<Link> link = link_;
    ++ingest_in_flight_;
    Status posted = impl_->scheduler_->PostOrdered(
        session_->lane, Job{[impl, session, link, msg, bytes] {
                              HandleMessage(impl, session, link, *msg, bytes);
                              IngestDone(link);
                            },
                            [link] { IngestDone(link); }});
    if (!posted.ok()) {
      --ingest_in_flight_;
      if (posted.code() == StatusCode::kNotFound) {
        // Its session is being retired (the lane goes just before): the
        // close ends this stream in a moment with the status that says how
        // (EndTrackStreams); read no more meanwhile.
        session_gone_ = true;
        return;
      }
      // Dropped, and it passes: the client writes it again (a window: its
      // newest, latest wins) after retry_after_s.
      const double retry_after_s = QueueFullRetryAfterS(*session_);
      const char* what = msg->has_keyframe() ? "keyframe"
                         : msg->has_window() ? "window (named by its reference keyframe)"
                         : msg->has_marginalized() ? "marginalisation notice (named by its first id)"
                                                   : "message";
      char after[32];
      std::snprintf(after, sizeof after, "%.3f s", retry_after_s);
      out_.push_back(StatusMessage(RefusedMessageId(*msg), v1::KeyframeStatus::CODE_ERROR,
                                   Err(grpc::StatusCode::RESOURCE_EXHAUSTED,
                                       std::string(what) + " refused: " + posted.message() + "; resend after " + after),
                                   "", retry_after_s));
      PumpLocked();
    }
    if (ingest_in_flight_ < impl_->opt_.max_keyframes_in_flight) {
      StartRead(&in_);
    } else {
      read_paused_ = true;
    }
  }

  void OnWriteDone(bool ok) override {
    std::lock_guard<std::mutex> lock(link_->mutex);
    writing_ = false;
    if (!out_.empty()) out_.pop_front();
    if (!ok) {
      cancelled_ = true;
      out_.clear();
    }
    if (pending_finish_) {
      grpc::Status s = *pending_finish_;
      pending_finish_.reset();
      FinishLocked(s);
      return;
    }
    PumpLocked();
    MaybeFinishLocked();
  }

  void OnCancel() override {
    std::lock_guard<std::mutex> lock(link_->mutex);
    cancelled_ = true;
    MaybeFinishLocked();
  }

  void OnDone() override {
    {
      std::lock_guard<std::mutex> lock(link_->mutex);
      link_->reactor = nullptr;
    }
    if (session_) {
      session_->Touch();
      impl_->Log("session %s: tracking client disconnected", session_->id().c_str());
    }
    delete this;
  }

 private:
  static void HandleMessage(MappingServer::Impl* impl, const std::shared_ptr<Session>& s,
                            const std::shared_ptr<Link>& link, const v1::ClientMessage& msg, size_t bytes) {
    switch (msg.payload_case()) {
      case v1::ClientMessage::kKeyframe: {
        double retry_after_s = 0;
        grpc::Status st = s->AddKeyframe(msg.keyframe(), bytes, &retry_after_s);
        Send(link, st.ok() ? StatusMessage(msg.keyframe().id(), v1::KeyframeStatus::CODE_RECEIVED)
                           : StatusMessage(msg.keyframe().id(), v1::KeyframeStatus::CODE_ERROR, st, "", retry_after_s));
        return;
      }
      case v1::ClientMessage::kWindow: {
        KeyframeWindow window;
        uint64_t bad = 0;
        grpc::Status st = s->ApplyWindow(msg.window(), &window, &bad);
        if (!st.ok()) {
          Send(link, StatusMessage(bad, v1::KeyframeStatus::CODE_ERROR, st));
          return;
        }
        const uint64_t ref = window.reference().id;
        // When the stream is already gone the work still runs (the map gets
        // the depth; a resumed client resends the window for its answer).
        (void)AddMapWork(link);
        auto w = std::make_shared<KeyframeWindow>(std::move(window));
        Status posted = impl->scheduler_->PostLatest(
            s->lane, Job{[s, link, w, ref] {
                           // Older keyframes still without a status never were the
                           // reference of a window that got here (latest-wins slot: no
                           // other map work is waiting).
                           for (v1::KeyframeStatus& st : s->SkipUnfinished(
                                    ref, "no window made it the reference before one with a newer reference "
                                         "arrived (coalesced by the client or lost in a reconnect)")) {
                             v1::ServerMessage m;
                             *m.mutable_status() = std::move(st);
                             Send(link, std::move(m));
                           }
                           MapResult r = s->RunMapJob(*w);
                           for (v1::KeyframeStatus& earlier : r.earlier_statuses) {
                             s->RecordMapStatus(earlier);
                             v1::ServerMessage m;
                             *m.mutable_status() = std::move(earlier);
                             Send(link, std::move(m));
                           }
                           s->RecordMapStatus(r.status);
                           v1::ServerMessage status;
                           *status.mutable_status() = std::move(r.status);
                           Send(link, std::move(status));
                           if (r.has_depth) {
                             v1::ServerMessage depth;
                             *depth.mutable_rendered_depth() = std::move(r.rendered);
                             Send(link, std::move(depth));
                           }
                           MapDone(link);
                         },
                         [s, link, ref] {
                           // Called by PostLatest on this lane (or when the lane goes).
                           v1::ServerMessage m = StatusMessage(ref, v1::KeyframeStatus::CODE_SKIPPED, grpc::Status::OK,
                                                               "a newer window replaced its map work");
                           s->RecordMapStatus(m.status());
                           Send(link, std::move(m));
                           MapDone(link);
                         }});
        if (!posted.ok()) {
          Send(link, StatusMessage(ref, v1::KeyframeStatus::CODE_ERROR, Err(grpc::StatusCode::UNAVAILABLE, posted.message())));
          MapDone(link);
        }
        return;
      }
      case v1::ClientMessage::kMarginalized: {
        uint64_t bad = 0;
        grpc::Status st = s->ApplyMarginalized(msg.marginalized(), &bad);
        if (!st.ok()) Send(link, StatusMessage(bad, v1::KeyframeStatus::CODE_ERROR, st));
        return;
      }
      case v1::ClientMessage::PAYLOAD_NOT_SET:
        Send(link, StatusMessage(0, v1::KeyframeStatus::CODE_ERROR,
                                 Err(grpc::StatusCode::INVALID_ARGUMENT, "message carries no payload")));
        return;
    }
  }

  void AttachLocked() {
    if (in_.session_id().empty()) {
      FinishLocked(Err(grpc::StatusCode::FAILED_PRECONDITION, "the first Track message must name the session"));
      return;
    }
    if (in_.payload_case() != v1::ClientMessage::PAYLOAD_NOT_SET) {
      FinishLocked(Err(grpc::StatusCode::FAILED_PRECONDITION,
                       "the first Track message names the session and carries no payload"));
      return;
    }
    std::shared_ptr<Session> s;
    grpc::Status st = impl_->Authorize(ctx_, in_.session_id(), MappingServer::Impl::Access::kReadWrite, &s);
    if (!st.ok()) {
      FinishLocked(st);
      return;
    }
    if (s->track_streams.fetch_add(1) > 0) {
      s->track_streams.fetch_sub(1);
      FinishLocked(Err(grpc::StatusCode::FAILED_PRECONDITION,
                       "session " + s->id() + " already has an open Track stream"));
      return;
    }
    // Checked under the server's lock: a close that took the session out
    // before this ends the stream here, one after it finds the link.
    if (grpc::Status registered = impl_->RegisterTrack(s, link_); !registered.ok()) {
      s->track_streams.fetch_sub(1);
      FinishLocked(registered);
      return;
    }
    session_ = std::move(s);
    session_->Touch();
    impl_->Log("session %s: tracking client connected", session_->id().c_str());
    in_.Clear();
    StartRead(&in_);
  }

  void PumpLocked() {
    if (writing_ || finished_ || out_.empty()) return;
    writing_ = true;
    StartWrite(&out_.front());
  }

  void MaybeFinishLocked() {
    if (finished_) return;
    if (cancelled_) {
      FinishLocked(Err(grpc::StatusCode::CANCELLED, "cancelled"));
      return;
    }
    if (half_closed_ && ingest_in_flight_ == 0 && map_in_flight_ == 0 && out_.empty() && !writing_) {
      if (session_ && !closed_out_) {
        // All accepted work is answered: report what never became a reference.
        closed_out_ = true;
        std::shared_ptr<Session> s = session_;
        std::shared_ptr<Link> link = link_;
        ++ingest_in_flight_;
        Status posted = impl_->scheduler_->PostOrdered(
            s->lane, Job{[s, link] {
                           // The client is done: its last windows' mesh goes to viewers
                           // now, not after map.mesh_interval_s.
                           s->SyncMesh();
                           for (v1::KeyframeStatus& st : s->SkipUnfinished(
                                    UINT64_MAX, "the stream ended before a window made it the reference")) {
                             v1::ServerMessage m;
                             *m.mutable_status() = std::move(st);
                             Send(link, std::move(m));
                           }
                           IngestDone(link);
                         },
                         [link] { IngestDone(link); }});
        if (posted.ok()) return;
        --ingest_in_flight_;
      }
      FinishLocked(grpc::Status::OK);
    }
  }

  void FinishLocked(const grpc::Status& status) {
    if (finished_) return;
    if (writing_) {  // one operation at a time: finish after the write (the first reason given)
      if (!pending_finish_) pending_finish_ = status;
      return;
    }
    finished_ = true;
    out_.clear();
    // The session takes a new Track stream as soon as the client can see
    // this one ended (OnDone comes later).
    if (session_) session_->track_streams.fetch_sub(1);
    Finish(status);
  }

  MappingServer::Impl* impl_;
  grpc::CallbackServerContext* ctx_;
  std::shared_ptr<Link> link_;
  std::shared_ptr<Session> session_;
  v1::ClientMessage in_;
  std::deque<v1::ServerMessage> out_;
  std::optional<grpc::Status> pending_finish_;
  bool writing_ = false, half_closed_ = false, finished_ = false, cancelled_ = false, read_paused_ = false;
  bool closed_out_ = false;  // the end-of-stream statuses were queued
  bool session_gone_ = false;  // its lane is gone: EndForClose comes next
  int ingest_in_flight_ = 0, map_in_flight_ = 0;
};

// ============================================================= Mesh stream ===

class MeshReactor final : public grpc::ServerWriteReactor<v1::MeshUpdate> {
 public:
  struct Link {
    std::mutex mutex;
    MeshReactor* reactor = nullptr;
  };

  MeshReactor(MappingServer::Impl* impl, std::shared_ptr<Session> session, uint64_t since)
      : impl_(impl), session_(std::move(session)), link_(std::make_shared<Link>()) {
    link_->reactor = this;
    session_->viewer_streams.fetch_add(1);
    snapshot_ = since == 0;
    if (snapshot_) {
      until_ = session_->mesh_cache().generation();
    } else {
      cursor_.version = since;
      cursor_.index = {INT32_MAX, INT32_MAX, INT32_MAX};
    }
    std::shared_ptr<Link> link = link_;
    listener_ = session_->mesh_cache().AddListener([link] {
      std::lock_guard<std::mutex> lock(link->mutex);
      if (link->reactor) link->reactor->PumpLocked();
    });
    std::lock_guard<std::mutex> lock(link_->mutex);
    PumpLocked();
  }

  void OnWriteDone(bool ok) override {
    std::lock_guard<std::mutex> lock(link_->mutex);
    writing_ = false;
    if (pending_finish_) {
      grpc::Status s = *pending_finish_;
      pending_finish_.reset();
      FinishLocked(s);
      return;
    }
    if (!ok) {
      FinishLocked(Err(grpc::StatusCode::CANCELLED, "write failed"));
      return;
    }
    PumpLocked();
  }
  void OnCancel() override {
    std::lock_guard<std::mutex> lock(link_->mutex);
    FinishLocked(Err(grpc::StatusCode::CANCELLED, "cancelled"));
  }
  void OnDone() override {
    session_->mesh_cache().RemoveListener(listener_);
    {
      std::lock_guard<std::mutex> lock(link_->mutex);
      link_->reactor = nullptr;
    }
    session_->viewer_streams.fetch_sub(1);
    session_->Touch();
    delete this;
  }

 private:
  void PumpLocked() {
    if (writing_ || finished_) return;
    if (session_->closed.load()) {
      FinishLocked(grpc::Status::OK);
      return;
    }
    const size_t budget = impl_->opt_.mesh_batch_bytes;
    MeshPage page = session_->mesh_cache().Page(cursor_, snapshot_ ? until_ : 0, budget, snapshot_);
    if (!snapshot_ && page.blocks.empty()) {
      cursor_ = page.next;
      return;
    }
    msg_.Clear();
    msg_.set_generation(page.generation);
    msg_.set_lattice_step(session_->codec().step);
    if (snapshot_) {
      msg_.set_snapshot(true);
      msg_.set_last_of_snapshot(page.done);
      if (page.done) snapshot_ = false;
    }
    for (const EncodedBlock& b : page.blocks) {
      v1::MeshBlock* mb = msg_.add_blocks();
      mb->mutable_index()->set_x(b.index.x);
      mb->mutable_index()->set_y(b.index.y);
      mb->mutable_index()->set_z(b.index.z);
      mb->set_version(b.version);
      mb->set_draco(*b.draco);
    }
    cursor_ = page.next;
    writing_ = true;
    StartWrite(&msg_);
  }
  void FinishLocked(const grpc::Status& s) {
    if (finished_) return;
    if (writing_) {
      pending_finish_ = s;
      return;
    }
    finished_ = true;
    Finish(s);
  }

  MappingServer::Impl* impl_;
  std::shared_ptr<Session> session_;
  std::shared_ptr<Link> link_;
  uint64_t listener_ = 0;
  MeshCursor cursor_;
  uint64_t until_ = 0;
  bool snapshot_ = false, writing_ = false, finished_ = false;
  std::optional<grpc::Status> pending_finish_;
  v1::MeshUpdate msg_;
};

// ======================================================= Impl: the calls ===

grpc::Status MappingServer::Impl::Authorize(grpc::CallbackServerContext* ctx, const std::string& id, Access need,
                                            std::shared_ptr<Session>* out) {
  const auto& md = ctx->client_metadata();
  auto it = md.find(kTokenKey);
  if (it == md.end() || it->second.empty()) {
    return Err(grpc::StatusCode::UNAUTHENTICATED, std::string("missing metadata \"") + kTokenKey + "\" (the session's token)");
  }
  const std::string token(it->second.data(), it->second.size());
  if (id.empty()) return Err(grpc::StatusCode::INVALID_ARGUMENT, "session_id is empty");
  std::shared_ptr<Session> s;
  {
    std::lock_guard<std::mutex> lock(mutex_);
    auto found = sessions_.find(id);
    if (found == sessions_.end()) {
      if (busy_.count(id)) {  // being closed (saved) or loaded: not open now, maybe saved in a moment
        return Err(grpc::StatusCode::FAILED_PRECONDITION,
                   "session " + id + " is being closed or loaded, not open: call LoadSession once that is done");
      }
      if (saved_.count(id)) {
        return Err(grpc::StatusCode::FAILED_PRECONDITION,
                   "session " + id + " is saved but not open: call LoadSession first");
      }
      return Err(grpc::StatusCode::NOT_FOUND, "no session " + id.substr(0, 64));
    }
    s = found->second;
  }
  const Session::Identity& ident = s->identity();
  if (ConstantTimeEquals(token, ident.token)) {
    *out = std::move(s);
    return grpc::Status::OK;
  }
  if (ConstantTimeEquals(token, ident.viewer_token)) {
    if (need == Access::kViewer) {
      *out = std::move(s);
      return grpc::Status::OK;
    }
    return Err(grpc::StatusCode::PERMISSION_DENIED,
               "the viewer token of session " + id + " is read-only (it can describe, follow and download the mesh)");
  }
  return Err(grpc::StatusCode::PERMISSION_DENIED, "wrong token for session " + id);
}

grpc::ServerUnaryReactor* MappingServer::Impl::OnLane(grpc::CallbackServerContext* ctx,
                                                      const std::shared_ptr<Session>& s,
                                                      std::function<grpc::Status()> work) {
  grpc::ServerUnaryReactor* reactor = ctx->DefaultReactor();
  Status posted = scheduler_->PostOrdered(
      s->lane, Job{[reactor, work] { reactor->Finish(work()); },
                   [reactor] { reactor->Finish(Err(grpc::StatusCode::UNAVAILABLE, "the session closed before the call ran")); }});
  if (!posted.ok()) {
    reactor->Finish(posted.code() == StatusCode::kNotFound ? Err(grpc::StatusCode::NOT_FOUND, posted.message())
                                                           : ToGrpc(posted));
  }
  return reactor;
}

grpc::ServerUnaryReactor* MappingServer::Impl::OpenSession(grpc::CallbackServerContext* ctx,
                                                           const v1::OpenSessionRequest* req,
                                                           v1::OpenSessionResponse* resp) {
  grpc::ServerUnaryReactor* reactor = ctx->DefaultReactor();
  if (req->protocol_version() > kProtocolVersion) {
    reactor->Finish(Err(grpc::StatusCode::FAILED_PRECONDITION,
                        "protocol version " + std::to_string(req->protocol_version()) + " is newer than the server's " +
                            std::to_string(kProtocolVersion)));
    return reactor;
  }
  PinholeCamera K;
  if (Status st = CameraFromProto(req->camera(), &K); !st.ok()) {
    reactor->Finish(ToGrpc(st));
    return reactor;
  }
  Session::Identity ident;
  ident.id = RandomHex128().substr(0, 16);
  ident.client_name = req->client_name().substr(0, 256);
  ident.token = RandomHex128();
  ident.viewer_token = RandomHex128();
  ident.created_unix_s = NowUnixSeconds();
  {
    std::lock_guard<std::mutex> lock(mutex_);
    if (int(sessions_.size() + busy_.size()) >= opt_.max_sessions) {
      reactor->Finish(Err(grpc::StatusCode::RESOURCE_EXHAUSTED,
                          "the server holds its limit of " + std::to_string(opt_.max_sessions) + " sessions"));
      return reactor;
    }
  }
  auto created = Session::Create(ident, K, req->map(), opt_.map, opt_.session, Placer());
  if (!created.ok()) {
    reactor->Finish(ToGrpc(created.status()));
    return reactor;
  }
  std::shared_ptr<Session> s = std::move(*created);
  ObserveMesh(s);
  s->lane = scheduler_->AddLane();
  {
    std::lock_guard<std::mutex> lock(mutex_);
    if (int(sessions_.size() + busy_.size()) >= opt_.max_sessions) {
      scheduler_->RemoveLane(s->lane);
      reactor->Finish(Err(grpc::StatusCode::RESOURCE_EXHAUSTED,
                          "the server holds its limit of " + std::to_string(opt_.max_sessions) + " sessions"));
      return reactor;
    }
    sessions_[ident.id] = s;
  }
  resp->set_session_id(ident.id);
  resp->set_token(ident.token);
  resp->set_viewer_token(ident.viewer_token);
  resp->set_protocol_version(kProtocolVersion);
  Log("session %s: opened by \"%s\" (camera %dx%d, voxel %.4g, %u blocks) on %s%s", ident.id.c_str(),
      ident.client_name.c_str(), K.width, K.height, double(s->map_parameters().voxel_size()),
      s->map_parameters().max_blocks(), s->device().c_str(), LoadsText().c_str());
  reactor->Finish(grpc::Status::OK);
  return reactor;
}

grpc::ServerUnaryReactor* MappingServer::Impl::ListSessions(grpc::CallbackServerContext* ctx,
                                                            const v1::ListSessionsRequest*,
                                                            v1::ListSessionsResponse* resp) {
  std::lock_guard<std::mutex> lock(mutex_);
  for (const auto& [id, s] : sessions_) s->FillInfo(resp->add_sessions());
  for (const auto& [id, info] : saved_) {
    if (!sessions_.count(id)) *resp->add_sessions() = info;
  }
  grpc::ServerUnaryReactor* reactor = ctx->DefaultReactor();
  reactor->Finish(grpc::Status::OK);
  return reactor;
}

grpc::ServerUnaryReactor* MappingServer::Impl::DescribeSession(grpc::CallbackServerContext* ctx,
                                                               const v1::SessionRef* req, v1::SessionInfo* resp) {
  grpc::ServerUnaryReactor* reactor = ctx->DefaultReactor();
  std::shared_ptr<Session> s;
  grpc::Status st = Authorize(ctx, req->session_id(), Access::kViewer, &s);
  if (st.ok()) {
    s->FillInfo(resp);
  }
  reactor->Finish(st);
  return reactor;
}

StatusOr<uint64_t> MappingServer::Impl::SaveNow(const std::shared_ptr<Session>& s, v1::SessionInfo* listing) {
  auto bytes = s->Save(SessionDir(s->id()));
  if (!bytes.ok()) {
    Log("session %s: save FAILED: %s", s->id().c_str(), bytes.status().message().c_str());
    return bytes;
  }
  v1::SessionInfo info;
  s->FillInfo(&info);
  info.set_state(v1::SessionInfo::STATE_SAVED);
  info.clear_device();  // placed again when loaded
  if (listing != nullptr) {
    *listing = std::move(info);
  } else {
    std::lock_guard<std::mutex> lock(mutex_);
    saved_[s->id()] = info;
  }
  Log("session %s: saved to %s (%llu bytes)", s->id().c_str(), SessionDir(s->id()).c_str(),
      static_cast<unsigned long long>(*bytes));
  return bytes;
}

grpc::Status MappingServer::Impl::RegisterTrack(const std::shared_ptr<Session>& s,
                                               const std::shared_ptr<TrackLink>& link) {
  std::lock_guard<std::mutex> lock(mutex_);
  auto open = sessions_.find(s->id());
  if (open == sessions_.end() || open->second != s) {
    // Closed (or expired) since the stream was authorized.
    if (saved_.count(s->id())) {
      return Err(grpc::StatusCode::FAILED_PRECONDITION,
                 "session " + s->id() + " was closed and is saved but not open: call LoadSession first");
    }
    return Err(grpc::StatusCode::NOT_FOUND, "session " + s->id() + " was closed");
  }
  std::vector<std::weak_ptr<TrackLink>>& links = track_links_[s.get()];
  links.erase(std::remove_if(links.begin(), links.end(), [](const auto& l) { return l.expired(); }), links.end());
  links.push_back(link);
  return grpc::Status::OK;
}

void MappingServer::Impl::EndTrackStreams(const Session* s, const grpc::Status& status) {
  std::vector<std::weak_ptr<TrackLink>> links;
  {
    std::lock_guard<std::mutex> lock(mutex_);
    auto it = track_links_.find(s);
    if (it == track_links_.end()) return;
    links = std::move(it->second);
    track_links_.erase(it);
  }
  for (const auto& weak : links) {
    if (std::shared_ptr<TrackLink> link = weak.lock()) TrackReactor::EndForClose(link, status);
  }
}

StatusOr<std::string> MappingServer::Impl::SaveAndRetire(const std::shared_ptr<Session>& s, bool save,
                                                         const char* why, bool expired) {
  std::string path;
  Status result;
  std::optional<v1::SessionInfo> listing;  // listed as saved once retired (then LoadSession can take it)
  s->SyncMesh();  // viewers get the last windows' mesh before their streams end
  if (save) {
    listing.emplace();
    auto saved = SaveNow(s, &*listing);
    if (saved.ok()) {
      path = SessionDir(s->id());
    } else {
      result = saved.status();
      listing.reset();
    }
  } else {
    if (Status removed = RemoveTree(SessionDir(s->id())); !removed.ok()) {
      Log("session %s: %s", s->id().c_str(), removed.ToString().c_str());
    }
    std::lock_guard<std::mutex> lock(mutex_);
    saved_.erase(s->id());
  }
  s->closed.store(true);
  s->mesh_cache().Publish(s->mesh_cache().generation(), {});  // wakes viewers so their streams end
  s->mesh_cache().SetPublishHook(nullptr);
  if (opt_.mesh_observer.on_closed) opt_.mesh_observer.on_closed(s->id());
  scheduler_->RemoveLane(s->lane);
  // Its device memory and GPU share go now, before the caller hears of the
  // close: streams, this job and the caller may hold the object a while.
  s->Retire();
  bool listed = false;
  {
    std::lock_guard<std::mutex> lock(mutex_);
    if (listing) saved_[s->id()] = std::move(*listing);
    listed = saved_.count(s->id()) > 0;
    busy_.erase(s->id());
  }
  // Its Track stream ends now, with the code a new Track call on the
  // session gets from here on (saved: FAILED_PRECONDITION, load it first;
  // discarded or never saved: NOT_FOUND), rather than at the client's next
  // write.
  {
    const std::string what = "session " + s->id() + (expired ? " expired (no stream or call for " +
                                                                   std::to_string(int(std::ceil(opt_.idle_timeout_s))) +
                                                                   " s)"
                                                             : " was closed (CloseSession)");
    grpc::Status end;
    if (!path.empty()) {
      end = Err(grpc::StatusCode::FAILED_PRECONDITION,
                what + " and saved to " + path + ": call LoadSession to resume it");
    } else if (!save) {
      end = Err(grpc::StatusCode::NOT_FOUND, what + " and discarded");
    } else {
      end = Err(listed ? grpc::StatusCode::FAILED_PRECONDITION : grpc::StatusCode::NOT_FOUND,
                what + ", but saving it failed (" + result.message() + ")" +
                    (listed ? ": LoadSession gets its last earlier save" : ""));
    }
    EndTrackStreams(s.get(), end);
  }
  Log("session %s: %s", s->id().c_str(), why);
  if (!result.ok()) return result;
  return path;
}

grpc::ServerUnaryReactor* MappingServer::Impl::CloseSession(grpc::CallbackServerContext* ctx,
                                                            const v1::CloseSessionRequest* req,
                                                            v1::CloseSessionResponse* resp) {
  std::shared_ptr<Session> s;
  grpc::Status st = Authorize(ctx, req->session_id(), Access::kReadWrite, &s);
  if (!st.ok()) {
    grpc::ServerUnaryReactor* reactor = ctx->DefaultReactor();
    reactor->Finish(st);
    return reactor;
  }
  {
    std::lock_guard<std::mutex> lock(mutex_);
    if (sessions_.erase(s->id()) == 0) {  // a concurrent close won
      grpc::ServerUnaryReactor* reactor = ctx->DefaultReactor();
      reactor->Finish(Err(grpc::StatusCode::NOT_FOUND, "session " + s->id() + " is closing"));
      return reactor;
    }
    busy_.insert(s->id());
  }
  const bool discard = req->discard();
  return OnLane(ctx, s, [this, s, discard, resp] {
    auto path = SaveAndRetire(s, !discard, discard ? "closed (discarded)" : "closed");
    if (!path.ok()) return ToGrpc(path.status());
    resp->set_saved_path(*path);
    return grpc::Status::OK;
  });
}

grpc::ServerUnaryReactor* MappingServer::Impl::SaveSession(grpc::CallbackServerContext* ctx, const v1::SessionRef* req,
                                                           v1::SaveSessionResponse* resp) {
  std::shared_ptr<Session> s;
  grpc::Status st = Authorize(ctx, req->session_id(), Access::kReadWrite, &s);
  if (!st.ok()) {
    grpc::ServerUnaryReactor* reactor = ctx->DefaultReactor();
    reactor->Finish(st);
    return reactor;
  }
  return OnLane(ctx, s, [this, s, resp] {
    auto bytes = SaveNow(s);
    if (!bytes.ok()) return ToGrpc(bytes.status());
    resp->set_saved_path(SessionDir(s->id()));
    resp->set_bytes(*bytes);
    return grpc::Status::OK;
  });
}

grpc::ServerUnaryReactor* MappingServer::Impl::LoadSession(grpc::CallbackServerContext* ctx,
                                                           const v1::LoadSessionRequest* req,
                                                           v1::OpenSessionResponse* resp) {
  grpc::ServerUnaryReactor* reactor = ctx->DefaultReactor();
  const std::string id = req->session_id();
  if (!ValidSessionId(id)) {
    reactor->Finish(Err(grpc::StatusCode::INVALID_ARGUMENT, "session_id must be lower-case hex"));
    return reactor;
  }
  const auto& md = ctx->client_metadata();
  auto it = md.find(kTokenKey);
  if (it == md.end() || it->second.empty()) {
    reactor->Finish(Err(grpc::StatusCode::UNAUTHENTICATED,
                        std::string("missing metadata \"") + kTokenKey + "\" (the session's read-write token)"));
    return reactor;
  }
  const std::string token(it->second.data(), it->second.size());
  {
    std::lock_guard<std::mutex> lock(mutex_);
    auto open = sessions_.find(id);
    if (open != sessions_.end()) {
      // Already open: the holder of its read-write token gets its state back.
      std::shared_ptr<Session> s = open->second;
      if (!ConstantTimeEquals(token, s->identity().token)) {
        reactor->Finish(Err(grpc::StatusCode::PERMISSION_DENIED,
                            ConstantTimeEquals(token, s->identity().viewer_token)
                                ? "the viewer token of session " + id + " is read-only: LoadSession needs the read-write token"
                                : "wrong token for session " + id));
        return reactor;
      }
      return OnLane(ctx, s, [s, resp] {
        resp->set_session_id(s->id());
        resp->set_token(s->identity().token);
        resp->set_viewer_token(s->identity().viewer_token);
        resp->set_protocol_version(kProtocolVersion);
        for (uint64_t k : s->KeyframeIds()) resp->add_acknowledged_keyframes(k);
        for (v1::KeyframeStatus& st : s->FinalStatuses()) *resp->add_keyframe_states() = std::move(st);
        return grpc::Status::OK;
      });
    }
    if (busy_.count(id)) {
      reactor->Finish(Err(grpc::StatusCode::UNAVAILABLE, "session " + id + " is being saved or loaded; retry"));
      return reactor;
    }
    if (int(sessions_.size() + busy_.size()) >= opt_.max_sessions) {
      reactor->Finish(Err(grpc::StatusCode::RESOURCE_EXHAUSTED,
                          "the server holds its limit of " + std::to_string(opt_.max_sessions) + " sessions"));
      return reactor;
    }
    busy_.insert(id);
  }
  auto unbusy = [this, id] {
    std::lock_guard<std::mutex> lock(mutex_);
    busy_.erase(id);
  };
  Status posted = scheduler_->PostOrdered(
      server_lane_,
      Job{[this, reactor, resp, id, token, unbusy] {
            const std::string dir = SessionDir(id);
            if (!fs::exists(dir + "/session.txt")) {
              unbusy();
              reactor->Finish(Err(grpc::StatusCode::NOT_FOUND, "no saved session " + id));
              return;
            }
            auto loaded = Session::Load(dir, opt_.map, opt_.session, Placer());
            if (!loaded.ok()) {
              unbusy();
              Log("session %s: load FAILED: %s", id.c_str(), loaded.status().message().c_str());
              // No room on the GPUs, or a saved map over this server's
              // session.max_blocks, is the server's state, not the files'.
              const StatusCode code = loaded.status().code();
              reactor->Finish(Err(code == StatusCode::kResourceExhausted    ? grpc::StatusCode::RESOURCE_EXHAUSTED
                                  : code == StatusCode::kFailedPrecondition ? grpc::StatusCode::FAILED_PRECONDITION
                                                                            : grpc::StatusCode::DATA_LOSS,
                                  loaded.status().message()));
              return;
            }
            std::shared_ptr<Session> s = std::move(*loaded);
            if (!ConstantTimeEquals(token, s->identity().token)) {
              unbusy();
              reactor->Finish(Err(grpc::StatusCode::PERMISSION_DENIED,
                                  ConstantTimeEquals(token, s->identity().viewer_token)
                                      ? "the viewer token of saved session " + id +
                                            " is read-only: LoadSession needs the read-write token"
                                      : "wrong token for saved session " + id));
              return;
            }
            s->ReplaceTokens(RandomHex128(), RandomHex128());
            ObserveMesh(s);
            s->lane = scheduler_->AddLane();
            resp->set_session_id(id);
            resp->set_token(s->identity().token);
            resp->set_viewer_token(s->identity().viewer_token);
            resp->set_protocol_version(kProtocolVersion);
            for (uint64_t k : s->KeyframeIds()) resp->add_acknowledged_keyframes(k);
            for (v1::KeyframeStatus& st : s->FinalStatuses()) *resp->add_keyframe_states() = std::move(st);
            {
              std::lock_guard<std::mutex> lock(mutex_);
              busy_.erase(id);
              sessions_[id] = s;
            }
            Log("session %s: loaded from %s (%zu keyframes, %zu mesh blocks) on %s%s", id.c_str(), dir.c_str(),
                s->KeyframeIds().size(), s->mesh_cache().num_blocks(), s->device().c_str(), LoadsText().c_str());
            reactor->Finish(grpc::Status::OK);
          },
          [reactor, unbusy] {
            unbusy();
            reactor->Finish(Err(grpc::StatusCode::UNAVAILABLE, "the server is shutting down"));
          }});
  if (!posted.ok()) {
    unbusy();
    reactor->Finish(Err(grpc::StatusCode::UNAVAILABLE, posted.message()));
  }
  return reactor;
}

grpc::ServerUnaryReactor* MappingServer::Impl::DownloadMesh(grpc::CallbackServerContext* ctx,
                                                            const v1::DownloadMeshRequest* req, v1::MeshFile* resp) {
  std::shared_ptr<Session> s;
  grpc::Status st = Authorize(ctx, req->session_id(), Access::kViewer, &s);
  if (st.ok()) st = CheckDownloadFormat(req->format());
  if (!st.ok()) {
    grpc::ServerUnaryReactor* reactor = ctx->DefaultReactor();
    reactor->Finish(st);
    return reactor;
  }
  const auto format = req->format();
  return OnLane(ctx, s, [s, resp, format] {
    s->SyncMesh();  // the generation below is then the stream's too
    const TriangleMesh mesh = s->ExtractMesh();
    resp->set_format(format);
    resp->set_generation(s->mesh_cache().generation());
    resp->set_triangles(mesh.triangles.size());
    resp->set_lattice_step(s->codec().step);
    if (format == v1::DownloadMeshRequest::FORMAT_PLY) {
      resp->set_data(PlyBytes(mesh));
    } else if (format == v1::DownloadMeshRequest::FORMAT_OBJ) {
      resp->set_data(ObjBytes(mesh));
    } else {
      auto bytes = mesh::EncodeMesh(mesh, s->codec());
      if (!bytes.ok()) return ToGrpc(bytes.status());
      resp->set_data(std::move(*bytes));
    }
    return grpc::Status::OK;
  });
}

grpc::ServerBidiReactor<v1::ClientMessage, v1::ServerMessage>* MappingServer::Impl::Track(
    grpc::CallbackServerContext* ctx) {
  return new TrackReactor(this, ctx);
}

grpc::ServerWriteReactor<v1::MeshUpdate>* MappingServer::Impl::SubscribeMesh(grpc::CallbackServerContext* ctx,
                                                                             const v1::SubscribeMeshRequest* req) {
  std::shared_ptr<Session> s;
  grpc::Status st = Authorize(ctx, req->session_id(), Access::kViewer, &s);
  if (st.ok()) st = CheckSinceGeneration(req->since_generation(), s->mesh_cache().generation());
  if (!st.ok()) {
    // A reactor that only reports the error.
    class Refuse final : public grpc::ServerWriteReactor<v1::MeshUpdate> {
     public:
      explicit Refuse(const grpc::Status& s) { Finish(s); }
      void OnDone() override { delete this; }
    };
    return new Refuse(st);
  }
  s->Touch();
  Log("session %s: viewer subscribed (since generation %llu)", s->id().c_str(),
      static_cast<unsigned long long>(req->since_generation()));
  return new MeshReactor(this, s, req->since_generation());
}

// ================================================== Impl: the lifecycle ===

void MappingServer::Impl::ObserveMesh(const std::shared_ptr<Session>& s) {
  if (!opt_.mesh_observer.on_blocks) return;
  auto on_blocks = opt_.mesh_observer.on_blocks;
  const std::string id = s->id();
  const double step = s->codec().step;
  s->mesh_cache().SetPublishHook([on_blocks, id, step](uint64_t generation, const std::vector<EncodedBlock>& blocks) {
    on_blocks(id, step, generation, blocks);
  });
  const std::vector<EncodedBlock> all = s->mesh_cache().All();
  if (!all.empty()) on_blocks(id, step, s->mesh_cache().generation(), all);
}

void MappingServer::Impl::ScanStore() {
  std::error_code ec;
  for (const auto& entry : fs::directory_iterator(opt_.store_dir, ec)) {
    const std::string id = entry.path().filename().string();
    if (!entry.is_directory() || !ValidSessionId(id) || !fs::exists(entry.path() / "session.txt")) continue;
    v1::SessionInfo info;
    info.set_session_id(id);
    info.set_state(v1::SessionInfo::STATE_SAVED);
    auto meta = ReadFile((entry.path() / "session.txt").string());
    if (meta.ok()) {
      const size_t p = meta->find("\nclient_name ");
      if (p != std::string::npos) {
        const size_t e = meta->find('\n', p + 1);
        info.set_client_name(meta->substr(p + 13, e == std::string::npos ? std::string::npos : e - p - 13));
      }
    }
    saved_[id] = info;
  }
}

Status MappingServer::Impl::Start(const std::string& address) {
  TANDEM_RETURN_IF_ERROR(opt_.Validate());
  std::error_code ec;
  fs::create_directories(opt_.store_dir, ec);
  if (ec || !fs::is_directory(opt_.store_dir)) {
    return InvalidArgument("cannot create the store directory " + opt_.store_dir + ": " + ec.message());
  }
  TANDEM_ASSIGN_OR_RETURN(std::shared_ptr<grpc::ServerCredentials> credentials, MakeServerCredentials(opt_.tls));
  // The GPUs sessions are placed on (with their MVS engines), then the depth
  // source and map device every session gets.
  TANDEM_ASSIGN_OR_RETURN(std::string placement, PreparePlacement());
  TANDEM_ASSIGN_OR_RETURN(pipeline_description_, PrepareMapDefaults(&opt_.map));
  pipeline_description_ += "; " + placement;
  ScanStore();
  scheduler_ = std::make_unique<Scheduler>(opt_.scheduler);
  server_lane_ = scheduler_->AddLane();

  grpc::EnableDefaultHealthCheckService(true);
  grpc::reflection::InitProtoReflectionServerBuilderPlugin();
  grpc::ServerBuilder builder;
  if (!address.empty()) builder.AddListeningPort(address, credentials, &port_);  // "": in-process only
  builder.SetMaxReceiveMessageSize(opt_.max_receive_message_bytes);
  builder.RegisterService(this);
  server_ = builder.BuildAndStart();
  if (!server_ || (!address.empty() && port_ == 0)) {
    scheduler_->Stop();
    return InvalidArgument("cannot listen on " + address +
                           (opt_.tls.enabled() ? " (with TLS: are tls.cert_file and tls.key_file a matching pair?)" : ""));
  }
  if (auto* health = server_->GetHealthCheckService()) health->SetServingStatus("tandem.v1.Mapping", true);
  started_ = true;
  housekeeping_ = std::thread([this] { HousekeepingLoop(); });
  Log("listening on %s (port %d), store %s, %d workers", address.c_str(), port_, opt_.store_dir.c_str(),
      opt_.scheduler.num_workers);
  Log("%s", pipeline_description_.c_str());
  if (opt_.tls.enabled()) {
    Log("TLS on (certificate %s%s%s)", opt_.tls.cert_file.c_str(),
        opt_.tls.client_ca_file.empty() ? "; client certificates not requested" : "; client certificates required, CA ",
        opt_.tls.client_ca_file.c_str());
  } else {
    Log("TLS off: the port is insecure (plain-text gRPC); set tls.cert_file and tls.key_file to encrypt");
  }
  return Status::Ok();
}

StatusOr<std::string> MappingServer::Impl::PreparePlacement() {
  const bool cva = opt_.map.depth_source == DepthSourceKind::kCvaMvsNet;
  TANDEM_ASSIGN_OR_RETURN(MapDevice map_device, ResolveMapDevice(opt_.map.device));
  map_on_gpu_ = map_device == MapDevice::kCuda;
  const std::string& configured_mvs = opt_.map.mvs.device;
  const std::string mvs_device =
      !cva ? "cpu" : opt_.map.mvs_engine ? opt_.map.mvs_engine->device() : ResolveMvsDevice(configured_mvs);
  mvs_on_gpu_ = mvs_device != "cpu";
  const uint64_t limit = uint64_t(opt_.gpu_memory_limit_mib) << 20;
  auto list = [](const std::vector<int>& v) {
    std::string out;
    for (int g : v) out += (out.empty() ? "" : ", ") + std::to_string(g);
    return "[" + out + "]";
  };
  std::vector<int> gpus;
  std::string line;
  if (map_on_gpu_ || mvs_on_gpu_) {
    const int visible = VisibleGpuCount();
    for (int g : opt_.gpus) {
      if (g >= visible) {
        return FailedPrecondition("gpus: CUDA device " + std::to_string(g) + " is not visible (this server sees " +
                                  std::to_string(visible) + ")");
      }
    }
    gpus = opt_.gpus;
    if (gpus.empty()) {
      for (int g = 0; g < visible; ++g) gpus.push_back(g);
    }
    // An MVS device named cuda:N (or an engine given on one) pins every session there.
    if (mvs_on_gpu_ && (opt_.map.mvs_engine || configured_mvs.rfind("cuda:", 0) == 0)) {
      const int pinned = std::atoi(mvs_device.c_str() + 5);
      if (!opt_.gpus.empty() && opt_.gpus != std::vector<int>{pinned}) {
        return InvalidArgument("mvs.device " + mvs_device + " pins every session to GPU " + std::to_string(pinned) +
                               ", but gpus is " + list(opt_.gpus) +
                               ": set mvs.device to cuda (or auto) to place sessions over those GPUs");
      }
      if (pinned >= visible) {
        return FailedPrecondition("mvs.device " + mvs_device + ": this server sees " + std::to_string(visible) +
                                  " CUDA devices");
      }
      gpus = {pinned};
    }
    if (gpus.empty()) return FailedPrecondition("gpus: no CUDA device is visible, but the map or MVS is set to cuda");
  }
  // CVA-MVSNet on every GPU sessions may go to (each shared by the sessions placed there).
  std::vector<DevicePlacer::Gpu> book;
  for (int g : gpus) {
    std::shared_ptr<MvsEngine> engine;
    if (mvs_on_gpu_) {
      if (opt_.map.mvs_engine) {
        engine = opt_.map.mvs_engine;
      } else {
        MvsDepthOptions o = opt_.map.mvs;
        o.device = DeviceName(g);
        auto created = MvsEngine::Create(o);
        if (!created.ok()) {
          return Status(created.status().code(), "depth_source cva_mvsnet: " + created.status().message());
        }
        engine = std::move(*created);
      }
      gpu_engines_[g] = engine;
      mvs_feature_bytes_ = std::max(mvs_feature_bytes_, engine->feature_bytes());
    }
    const uint64_t base = engine ? engine->gpu_bytes() : 0;
    if (limit > 0 && base > limit) {
      return FailedPrecondition("gpu_memory_limit_mib " + std::to_string(opt_.gpu_memory_limit_mib) +
                                " is below what CVA-MVSNet alone takes on " + DeviceName(g) + " (" +
                                std::to_string(base >> 20) + " MiB, measured after its warm-up)");
    }
    book.push_back({g, base});
  }
  // PrepareMapDefaults describes the first GPU's engine (and makes none of its own).
  if (!gpu_engines_.empty()) opt_.map.mvs_engine = gpu_engines_.begin()->second;
  placer_ = std::make_unique<DevicePlacer>(book, limit);
  if (gpus.empty()) {
    std::vector<std::string> notes;
    if (!opt_.gpus.empty()) notes.push_back("gpus " + list(opt_.gpus) + " ignored: no session work runs on CUDA");
    if (limit > 0) notes.push_back("gpu_memory_limit_mib does not apply");
    line = "sessions run on the CPU";
    for (size_t i = 0; i < notes.size(); ++i) line += (i == 0 ? " (" : "; ") + notes[i];
    return notes.empty() ? line : line + ")";
  }
  line = "sessions placed on the least loaded of GPUs " + list(gpus) +
         " (fewest sessions, then fewest accounted bytes, then lowest index)";
  line += limit > 0 ? ", at most " + std::to_string(opt_.gpu_memory_limit_mib) + " MiB accounted per GPU"
                    : ", no GPU memory limit";
  if (mvs_on_gpu_) {
    line += "; CVA-MVSNet on each (" + std::to_string(book.front().base_bytes >> 20) + " MiB after warm-up, " +
            std::to_string(mvs_feature_bytes_ >> 10) + " KiB of features per keyframe)";
  }
  if (opt_.scheduler.num_workers < int(gpus.size())) {
    line += "; note: scheduler.num_workers " + std::to_string(opt_.scheduler.num_workers) +
            " is below the number of GPUs, so not every GPU can be busy at once";
  }
  return line;
}

SessionPlacer MappingServer::Impl::Placer() {
  return [this](const tsdf::TsdfOptions& map, const PinholeCamera& camera) -> StatusOr<SessionPlacement> {
    SessionPlacement p;
    if (!placer_ || !placer_->has_gpus()) return p;
    const int cached_keyframes = mvs_on_gpu_ ? opt_.map.mvs.num_views + 1 : 0;
    const uint64_t bytes = EstimateSessionGpuBytes(map.max_blocks, camera.width, camera.height, map_on_gpu_,
                                                   cached_keyframes, mvs_feature_bytes_);
    TANDEM_ASSIGN_OR_RETURN(std::shared_ptr<const DevicePlacer::Placement> placed, placer_->Place(bytes));
    p.gpu = placed->device;
    auto engine = gpu_engines_.find(p.gpu);
    if (engine != gpu_engines_.end()) p.mvs_engine = engine->second;
    p.reserve_budget = map_on_gpu_ && placer_->limit_bytes() > 0;
    p.lease = std::move(placed);
    return p;
  };
}

std::string MappingServer::Impl::LoadsText() const {
  if (!placer_ || !placer_->has_gpus()) return "";
  std::string out;
  for (const GpuLoad& g : placer_->loads()) {
    char buf[96];
    std::snprintf(buf, sizeof buf, "%s%s %d sessions %.1f MiB", out.empty() ? " (GPU loads: " : ", ",
                  DeviceName(g.device).c_str(), g.sessions, double(g.accounted_bytes) / double(1 << 20));
    out += buf;
  }
  return out + ")";
}

void MappingServer::Impl::HousekeepingLoop() {
  double seconds = std::min(1.0, std::max(0.02, opt_.idle_timeout_s / 4));
  if (opt_.map.mesh_interval_s > 0) seconds = std::min(seconds, std::max(0.02, opt_.map.mesh_interval_s / 4));
  const auto period = std::chrono::duration<double>(seconds);
  std::unique_lock<std::mutex> lock(mutex_);
  while (!stopping_) {
    housekeeping_cv_.wait_for(lock, period);
    if (stopping_) break;
    const double now = NowUnixSeconds();
    std::vector<std::shared_ptr<Session>> expired;
    for (auto it = sessions_.begin(); it != sessions_.end();) {
      const std::shared_ptr<Session>& s = it->second;
      if (s->track_streams.load() == 0 && s->viewer_streams.load() == 0 &&
          now - s->last_activity_unix_s() > opt_.idle_timeout_s) {
        expired.push_back(s);
        busy_.insert(s->id());
        it = sessions_.erase(it);
      } else {
        ++it;
      }
    }
    // Meshes that waited map.mesh_interval_s with no window to publish them.
    std::vector<std::shared_ptr<Session>> flush;
    for (const auto& [id, s] : sessions_) {
      if (s->ClaimMeshFlush()) flush.push_back(s);
    }
    lock.unlock();
    for (const auto& s : flush) {
      // Only on an idle lane: queued work of the session goes first (a map
      // job publishes by itself) and no client message loses a queue place.
      Status posted =
          scheduler_->PostIfIdle(s->lane, Job{[s] { s->FlushMesh(); }, [s] { s->ReleaseMeshFlushClaim(); }});
      if (!posted.ok()) s->ReleaseMeshFlushClaim();  // busy: a later pass tries again
    }
    for (const auto& s : expired) {
      Status posted = scheduler_->PostOrdered(
          s->lane, Job{[this, s] { (void)SaveAndRetire(s, true, "expired (idle)", /*expired=*/true); },
                       [this, s] {
                         std::lock_guard<std::mutex> l(mutex_);
                         busy_.erase(s->id());
                       }});
      if (!posted.ok()) {
        std::lock_guard<std::mutex> l(mutex_);
        busy_.erase(s->id());
      }
    }
    lock.lock();
  }
}

void MappingServer::Impl::Shutdown() {
  {
    std::lock_guard<std::mutex> lock(mutex_);
    if (!started_ || stopping_) return;
    stopping_ = true;
  }
  housekeeping_cv_.notify_all();
  if (housekeeping_.joinable()) housekeeping_.join();
  Log("shutting down: ending calls, then saving %zu sessions", num_open());
  // Streams are cancelled after a short grace period; queued work goes on.
  server_->Shutdown(std::chrono::system_clock::now() + std::chrono::milliseconds(500));
  std::vector<std::shared_ptr<Session>> open;
  {
    std::lock_guard<std::mutex> lock(mutex_);
    for (auto& [id, s] : sessions_) open.push_back(s);
  }
  for (const auto& s : open) {
    scheduler_->WaitIdle(s->lane);
    (void)SaveNow(s);
    s->closed.store(true);
  }
  scheduler_->WaitIdle(server_lane_);
  scheduler_->Stop();
  server_->Wait();
  {
    std::lock_guard<std::mutex> lock(mutex_);
    sessions_.clear();
    shut_down_ = true;
  }
  shutdown_cv_.notify_all();
  Log("stopped");
}

// ============================================================ MappingServer ===

MappingServer::MappingServer(ServerOptions options) : impl_(std::make_unique<Impl>(std::move(options))) {}
MappingServer::~MappingServer() { Shutdown(); }
Status MappingServer::Start(const std::string& address) { return impl_->Start(address); }
int MappingServer::port() const { return impl_->port_; }
void MappingServer::Shutdown() { impl_->Shutdown(); }
void MappingServer::Wait() { impl_->Wait(); }
size_t MappingServer::num_open_sessions() const {
  std::lock_guard<std::mutex> lock(impl_->mutex_);
  return impl_->sessions_.size();
}
std::vector<GpuLoad> MappingServer::gpu_loads() const {
  return impl_->placer_ ? impl_->placer_->loads() : std::vector<GpuLoad>{};
}
Scheduler::Stats MappingServer::scheduler_stats() const {
  return impl_->scheduler_ ? impl_->scheduler_->stats() : Scheduler::Stats{};
}
std::shared_ptr<grpc::Channel> MappingServer::InProcessChannel() const {
  if (!impl_->server_) return nullptr;
  grpc::ChannelArguments args;
  args.SetMaxReceiveMessageSize(64 << 20);
  return impl_->server_->InProcessChannel(args);
}
StatusOr<StageTotals> MappingServer::SessionStageTotals(const std::string& session_id) const {
  std::lock_guard<std::mutex> lock(impl_->mutex_);
  auto it = impl_->sessions_.find(session_id);
  if (it == impl_->sessions_.end()) return NotFound("session " + session_id + " is not open");
  return it->second->stage_totals();
}
std::string MappingServer::pipeline_description() const { return impl_->pipeline_description_; }

}  // namespace tandem::service
