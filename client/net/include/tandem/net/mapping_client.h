// The tracking client's side of the tandem.v1.Mapping service.
//
// MappingClient opens (or resumes) a session and runs its Track stream on
// its own threads, so the caller (the VO's keyframe callback) never waits
// for the network:
//   - AddKeyframe / UpdateWindow / Marginalize only queue and return.
//     Keyframes stay in a bounded store until the server acknowledges them
//     (KeyframeStatus CODE_RECEIVED, or acknowledged_keyframes when the
//     session is resumed); the newest window replaces one not yet sent
//     (latest wins, as on the server); marginalised ids accumulate.
//   - A sender thread encodes keyframes (JPEG image, 16-bit PNG sensor
//     depth) once and writes, keyframes first in id order, then
//     marginalisation notices, then the newest window; one write at a time.
//     One keyframe is in flight at a time: the next is written once the
//     server has answered the previous one, because the server stores ids
//     only in increasing order (a keyframe refused while a later one got
//     in could never be stored). A window is written with the members the
//     server holds; while some are still on their way it waits for them
//     (or, once more members are held than the last window written had,
//     goes out without the missing ones and again when they are held).
//     Marginalisation notices wait for their keyframes likewise.
//   - A keyframe the server refuses for a reason that passes (its byte-rate
//     limit or a full queue: KeyframeStatus.retry_after_s > 0) is kept and
//     written again after max(retry_after_s, retry_backoff_s). It is never
//     dropped while the session lives. A server older than retry_after_s
//     sends RESOURCE_EXHAUSTED without it for such refusals (and, alas,
//     also for a session at its keyframe limit); those are retried after a
//     back-off of our own: retry_backoff_s, doubling on each refusal of the
//     same keyframe up to max_retry_backoff_s; a chain that succeeds leaves
//     half its last delay as the next chain's first (the rate is learnt, not
//     hammered). Any other refusal is final (bad image, pose or order; a
//     keyframe larger than the session's byte-rate limit lets through; a
//     session at its keyframe limit): the keyframe is dropped from the
//     store, reported once (ClientEvent kKeyframeRejected) and left out of
//     later windows.
//   - A window or marginalisation notice the server refuses for now (its
//     work queue for the session was full; named by the window's reference
//     or the notice's first id, with retry_after_s > 0) is written again
//     after max(retry_after_s, retry_backoff_s): the window only if no newer
//     one went out meanwhile (latest wins), the notice's ids always.
//   - A reader thread turns RenderedDepth into the depth callback (z-depth,
//     keyframe frame, VO scale) and statuses into acknowledgements.
//   - StartNewSession (the VO reset and began an unrelated map) ends the
//     session after everything added so far: the stream is finished (all
//     keyframes acknowledged, windows answered), the session saved on the
//     server and left open for its viewers (the server closes it when idle),
//     then a new session (or a resumed one) takes what is added next.
//   - When the stream or the server goes away the client reconnects with
//     exponential back-off, calls LoadSession to resume the same session
//     (the server may have restarted: tokens can change, see
//     SetCredentialsCallback), drops what the server already holds and
//     resends the rest: keyframes not acknowledged, and windows written
//     whose reference got no final status (their work or answer was lost).
//     Marginalisation notices get no answer, so every id the session's
//     notices named is written again in a notice on the resumed stream
//     (those the server holds; ids of keyframes still on their way follow
//     their acknowledgement as usual): a notice written as the stream broke,
//     or applied after the server's last save before it went away, is not
//     lost. A resume refused in a way no retry changes (LoadSession:
//     FAILED_PRECONDITION, e.g. a saved map over the server's
//     session.max_blocks; NOT_FOUND, PERMISSION_DENIED, DATA_LOSS,
//     INVALID_ARGUMENT, UNAUTHENTICATED) ends the client at once: Finish
//     returns FailedPrecondition with the server's message. Refusals that
//     pass (RESOURCE_EXHAUSTED, UNAVAILABLE) are retried with the back-off;
//     this is the keyframes' rule (retry_after_s / RESOURCE_EXHAUSTED pass,
//     a full session's FAILED_PRECONDITION is final). StartNewSession's
//     session follows it too.
//
// Typical use (tandem_client):
//   auto client = MappingClient::Create(options, camera).value();
//   client->Open();                 // or Open(&saved_credentials)
//   client->SetDepthCallback(...);  client->Start();
//   ... AddKeyframe / UpdateWindow / Marginalize from the VO ...
//   client->Finish(30.0);           // everything acknowledged and answered
#pragma once

#include <cstdint>
#include <functional>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "tandem/common/camera.h"
#include "tandem/common/geometry.h"
#include "tandem/common/image.h"
#include "tandem/common/status.h"
#include "tandem/net/channel_security.h"

namespace grpc {
class Channel;
}

namespace tandem::net {

struct ClientOptions {
  std::string server_address;              ///< "host:port" (required)
  std::string client_name = "tandem_client";
  double voxel_size = 0;                   ///< map voxel in VO units; 0 = server default
  int jpeg_quality = 90;                   ///< keyframe images, [1, 100]
  double depth_png_scale = 5000;           ///< sensor depth on the wire: value = depth * scale (VO units)
  size_t max_pending_keyframes = 512;      ///< unacknowledged keyframes kept for resending; the oldest is dropped beyond
  double initial_backoff_s = 0.1;          ///< first reconnect delay; doubles up to max_backoff_s
  double max_backoff_s = 4.0;
  /// The least delay before a message refused for now is written again
  /// (the server's retry_after_s when longer). From a server that sends no
  /// retry_after_s, a keyframe refused with RESOURCE_EXHAUSTED waits this
  /// long, doubling per refusal up to max_retry_backoff_s.
  double retry_backoff_s = 0.05;
  double max_retry_backoff_s = 2.0;
  double rpc_timeout_s = 5.0;              ///< OpenSession / LoadSession deadline
  int max_receive_message_bytes = 64 << 20;
  ChannelSecurity security;                ///< TLS when security.ca_file is set; else insecure
  /// Optional: a ready channel to use instead of connecting to
  /// server_address (e.g. MappingServer::InProcessChannel() for the
  /// one-process pipeline); server_address is then only a label.
  std::shared_ptr<grpc::Channel> channel;
  Status Validate() const;
};

/// What identifies a session to the server (persist it to resume after a restart).
struct SessionCredentials {
  std::string session_id, token, viewer_token;
};

/// A new keyframe. Images are shared, never copied.
struct KeyframeUpload {
  uint64_t id = 0;          ///< strictly increasing
  double timestamp = 0;     ///< seconds
  std::shared_ptr<const ImageRgb> image;         ///< the camera's size (required)
  SE3 T_world_cam;          ///< VO scale
  double affine_a = 0, affine_b = 0;
  std::shared_ptr<const DepthMap> sensor_depth;  ///< z-depth in VO units, or null
  /// Mean depth of the VO's sparse points seen from it (VO units; 0 =
  /// unknown): the server's MVS depth range starts from it.
  double mean_sparse_depth = 0;
};

struct WindowMemberPose {
  uint64_t keyframe_id = 0;
  SE3 T_world_cam;
  double affine_a = 0, affine_b = 0;
};

struct ClientStats {
  uint64_t keyframes_added = 0;        ///< handed to AddKeyframe (new ids)
  uint64_t keyframes_already_stored = 0;  ///< skipped: the resumed session holds them
  uint64_t keyframes_written = 0;      ///< writes, resends included
  uint64_t keyframes_resent = 0;
  uint64_t keyframes_acknowledged = 0;
  uint64_t keyframes_rejected = 0;     ///< CODE_ERROR for the keyframe itself, final (not resent)
  uint64_t keyframe_refusals = 0;      ///< refusals that pass (rate limit, full queue): kept and retried
  uint64_t keyframes_retried = 0;      ///< writes after such a refusal (also in keyframes_resent)
  double retry_delay_s_last = 0, retry_delay_s_max = 0;  ///< back-off before those writes
  uint64_t keyframes_dropped = 0;      ///< pending store full
  uint64_t windows_added = 0, windows_written = 0, windows_coalesced = 0;
  /// Written without members still on their way (they follow in a later write).
  uint64_t windows_written_partial = 0;
  uint64_t windows_resent = 0;         ///< written again on a new stream: no answer for its reference had come
  /// Windows refused for now (the server's queue full), and those written
  /// again after it (a newer window written meanwhile replaces the resend).
  uint64_t window_refusals = 0, windows_retried = 0;
  uint64_t marginalized_refusals = 0;  ///< marginalisation notices refused for now (their ids go again)
  /// Marginalised ids written again on a resumed stream (the server
  /// acknowledges no notice, so every earlier one it holds goes again).
  uint64_t marginalized_resent = 0;
  /// Final map statuses received (one per keyframe; "already fused" answers to resent windows included).
  uint64_t fused = 0, skipped = 0, errors = 0;
  uint64_t keyframes_with_final_status = 0;  ///< distinct ids that got FUSED, SKIPPED or a map ERROR
  uint64_t depths_received = 0;
  double depth_rtt_ms_last = 0, depth_rtt_ms_mean = 0;  ///< UpdateWindow -> RenderedDepth of its newest member
  uint64_t bytes_up = 0, bytes_down = 0;  ///< protobuf payload bytes on the Track stream
  uint64_t reconnects = 0;
  uint64_t sessions = 1;               ///< sessions streamed to: 1 + those StartNewSession began
  bool connected = false;
  size_t pending_keyframes = 0;
  std::string last_error;
};

/// What a user should hear about once (MappingClient::SetEventCallback).
struct ClientEvent {
  enum class Kind {
    kKeyframeRetry,     ///< refused for now (rate limit, full queue); written again after delay_s
    kWindowRetry,       ///< the newest window refused for now (full queue); written again after delay_s
    kKeyframeRejected,  ///< refused for good (bad input); dropped, not resent
    kSessionSaved,      ///< a finished map's session was saved (message: the server's path or the error)
    kSessionStarted,    ///< StartNewSession's session is open (session: its credentials)
  };
  Kind kind = Kind::kKeyframeRetry;
  uint64_t keyframe_id = 0;  ///< kWindowRetry: the window's reference
  int attempt = 0;       ///< kKeyframeRetry: refusals of this keyframe so far (1, 2, ...)
  double delay_s = 0;    ///< kKeyframeRetry, kWindowRetry: the wait before the next write
  std::string message;   ///< the server's reason
  SessionCredentials session;  ///< the session concerned
  /// kKeyframeRetry, kWindowRetry: the server's KeyframeStatus.retry_after_s
  /// (0 from a server older than the field: delay_s is then our back-off).
  double retry_after_s = 0;
};

/// How StartNewSession opens the next session.
struct NextSession {
  /// Empty: "<ClientOptions::client_name>-N", N = 2, 3, ... the session's number.
  std::string client_name;
  /// Resume these (LoadSession) instead of opening a new session, e.g. a
  /// restarted client's saved credentials for this map; when the server
  /// no longer has them a new session is opened.
  std::optional<SessionCredentials> resume;
  /// Called (on the sender thread) with its credentials when it is open and
  /// whenever a resume changes its tokens; null: the SetCredentialsCallback one.
  std::function<void(const SessionCredentials&)> on_credentials;
};

class MappingClient {
 public:
  /// Rendered depth of a keyframe: z-depth (0 = none) in its camera, VO scale.
  using DepthCallback = std::function<void(uint64_t keyframe_id, const SE3& T_world_cam, DepthMap depth)>;
  using CredentialsCallback = std::function<void(const SessionCredentials&)>;
  using EventCallback = std::function<void(const ClientEvent&)>;

  static StatusOr<std::unique_ptr<MappingClient>> Create(const ClientOptions& options, const PinholeCamera& camera);
  ~MappingClient();  ///< cancels the stream and joins the threads (no Finish)
  MappingClient(const MappingClient&) = delete;
  MappingClient& operator=(const MappingClient&) = delete;

  /// OpenSession (resume == nullptr) or LoadSession of saved credentials;
  /// blocks for one call (rpc_timeout_s). The ids the server already holds
  /// are never sent again.
  Status Open(const SessionCredentials* resume = nullptr);
  /// The session now streamed to (after StartNewSession: the newest open one).
  SessionCredentials credentials() const;
  /// Every session of this client, the first one first (a session
  /// StartNewSession asked for appears once it is open).
  std::vector<SessionCredentials> sessions() const;
  /// Ids the server held when the session was opened or last resumed.
  std::vector<uint64_t> acknowledged_at_open() const;

  /// Set before Start(); called on the reader thread.
  void SetDepthCallback(DepthCallback callback);
  /// Called (on the sender thread) when a resume got new tokens.
  void SetCredentialsCallback(CredentialsCallback callback);
  /// Set before Start(); called on the stream threads, never under a lock.
  void SetEventCallback(EventCallback callback);
  /// Starts the stream threads (after Open).
  void Start();

  // ---- thread-safe, never block on the network ----
  void AddKeyframe(KeyframeUpload keyframe);
  /// Members oldest first; members the server neither holds nor will get
  /// (rejected or dropped keyframes) are left out.
  void UpdateWindow(std::vector<WindowMemberPose> members);
  void Marginalize(const std::vector<uint64_t>& keyframe_ids);
  /// Everything added from now on belongs to a new session (a new map: the
  /// VO reset); the current one is finished, saved and left open first (see
  /// the top of this file). Ignored while nothing was added since the
  /// current session (or the last StartNewSession) began.
  void StartNewSession(NextSession next = {});

  /// Waits until every keyframe is acknowledged and every queued message is
  /// written (in every session StartNewSession began), half-closes, and
  /// waits for the server's answers and the end of the stream (reconnecting
  /// as needed). DeadlineExceeded-like
  /// ResourceExhausted after `timeout_s`.
  Status Finish(double timeout_s);

  ClientStats stats() const;

  struct Impl;

 private:
  explicit MappingClient(std::unique_ptr<Impl> impl);
  std::unique_ptr<Impl> impl_;
};

/// "1.2 MB" style sizes for logs.
std::string HumanBytes(double bytes);

}  // namespace tandem::net
