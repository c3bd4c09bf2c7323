#include "tandem/net/mapping_client.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <condition_variable>
#include <cstdio>
#include <deque>
#include <map>
#include <mutex>
#include <optional>
#include <set>
#include <thread>

#include <grpcpp/grpcpp.h>

#include "tandem/service/image_codec.h"
#include "channel.h"
#include "tandem/v1/mapping.grpc.pb.h"
#include "wire_convert.h"

namespace tandem::net {
namespace {

using Clock = std::chrono::steady_clock;
constexpr char kTokenKey[] = "tandem-session-token";
constexpr uint32_t kProtocolVersion = 1;

double SecondsSince(Clock::time_point t) { return std::chrono::duration<double>(Clock::now() - t).count(); }

// A LoadSession (resume) or OpenSession refusal that no retry can change.
bool ResumeRefusalIsFinal(grpc::StatusCode code) {
  switch (code) {
    case grpc::StatusCode::PERMISSION_DENIED:
    case grpc::StatusCode::NOT_FOUND:
    case grpc::StatusCode::INVALID_ARGUMENT:
    case grpc::StatusCode::UNAUTHENTICATED:
    case grpc::StatusCode::DATA_LOSS:
    case grpc::StatusCode::FAILED_PRECONDITION:
      return true;
    default:
      return false;
  }
}


}  // namespace

Status ClientOptions::Validate() const {
  if (server_address.empty() && !channel) return InvalidArgument("server_address is required (host:port)");
  if (!(voxel_size >= 0)) return InvalidArgument("voxel_size must be >= 0");
  if (jpeg_quality < 1 || jpeg_quality > 100) return InvalidArgument("jpeg_quality must be in [1, 100]");
  if (!(depth_png_scale > 0)) return InvalidArgument("depth_png_scale must be > 0");
  if (max_pending_keyframes < 1) return InvalidArgument("max_pending_keyframes must be >= 1");
  if (!(initial_backoff_s > 0) || !(max_backoff_s >= initial_backoff_s)) {
    return InvalidArgument("backoff: need 0 < initial_backoff_s <= max_backoff_s");
  }
  if (!(retry_backoff_s > 0) || !(max_retry_backoff_s >= retry_backoff_s)) {
    return InvalidArgument("retry back-off: need 0 < retry_backoff_s <= max_retry_backoff_s");
  }
  if (!(rpc_timeout_s > 0)) return InvalidArgument("rpc_timeout_s must be > 0");
  if (max_receive_message_bytes < 1024) return InvalidArgument("max_receive_message_bytes must be >= 1024");
  return security.Validate();
}

std::string HumanBytes(double b) {
  char buf[32];
  if (b < 1e3) std::snprintf(buf, sizeof buf, "%.0f B", b);
  else if (b < 1e6) std::snprintf(buf, sizeof buf, "%.1f kB", b / 1e3);
  else if (b < 1e9) std::snprintf(buf, sizeof buf, "%.2f MB", b / 1e6);
  else std::snprintf(buf, sizeof buf, "%.2f GB", b / 1e9);
  return buf;
}

// ================================================================== Impl ===

struct MappingClient::Impl {
  struct Pending {
    KeyframeUpload upload;
    std::shared_ptr<const v1::ClientMessage> encoded;  // built once by the sender
    bool sent_on_stream = false;  // written on the current stream, no answer yet
    int writes = 0;
    int refusals = 0;             // retryable refusals in a row
    double last_delay_s = 0;      // the back-off before the latest retry
    Clock::time_point retry_at{};  // not written again before
  };
  // A session StartNewSession asked for: what was added for it meanwhile.
  // Its keyframes are those with ids >= first_id (below the next one's).
  struct Upcoming {
    uint64_t first_id = 0;
    NextSession next;
    std::optional<std::vector<WindowMemberPose>> window;
    std::set<uint64_t> marginalized;
  };

  ClientOptions opt;
  PinholeCamera camera;
  std::shared_ptr<grpc::Channel> channel;
  std::unique_ptr<v1::Mapping::Stub> stub;
  DepthCallback depth_cb;
  CredentialsCallback credentials_cb;
  EventCallback event_cb;

  mutable std::mutex mutex;
  std::condition_variable cv;  // work, acks, stream state
  SessionCredentials creds;
  CredentialsCallback session_credentials_cb;  // of the current session (NextSession), else credentials_cb
  std::vector<SessionCredentials> all_sessions;
  std::vector<uint64_t> acked_at_open;
  std::set<uint64_t> acknowledged;  // held by the server (any session of this client)
  std::map<uint64_t, Pending> pending;
  // Windows written whose reference has no final status yet, by reference
  // id: resent (in id order, before newer windows) on the next stream.
  struct Unanswered {
    std::shared_ptr<const v1::ClientMessage> window;
    int resends = 0;
    bool queued = false;
    // Set when the server refused it for now (its work queue was full):
    // queued for a write no sooner than this, unless a newer window went out.
    std::optional<Clock::time_point> retry_at;
  };
  std::map<uint64_t, Unanswered> unanswered;
  // Marginalisation notices written on this stream, by first id (what a
  // refusal for now names): their ids go out again after it.
  std::map<uint64_t, std::vector<uint64_t>> marginalized_written;
  Clock::time_point marginalized_retry_at{};  // refused notices wait until then
  std::set<uint64_t> final_status;  // ids with a FUSED / SKIPPED / map ERROR status
  uint64_t newest_added = 0;
  bool any_added = false;
  bool added_since_boundary = false;  // a keyframe for the newest session (current or upcoming)
  // The current session's newest window, until written with all its members
  // (a window waiting for members may go out without them first).
  std::optional<std::vector<WindowMemberPose>> window;
  uint64_t window_written_newest = 0;  // newest member of the last window written (this session)
  std::set<uint64_t> marginalized;     // not yet written
  // Every id written in a marginalisation notice of the current session.
  // The server acknowledges no notice, and one may be lost (written as the
  // stream broke, or applied after the server's last save before it went
  // away): a resumed stream writes those it holds again (harmless twice).
  std::set<uint64_t> marginalized_sent;
  std::deque<Upcoming> upcoming;       // sessions after the current one, in order
  std::map<uint64_t, Clock::time_point> depth_asked;  // newest member -> UpdateWindow time
  double retry_first_s = 0;  // first back-off of the next refusal chain
  ClientStats st;
  double rtt_sum_ms = 0;

  bool started = false, stopping = false, finishing = false, finished = false;
  Status finish_status;
  std::thread sender;

  // The current stream (the sender thread owns it; the reader only reads).
  grpc::ClientContext* live_ctx = nullptr;

  grpc::Status LoadSession(SessionCredentials* c, std::vector<uint64_t>* acks,
                           std::vector<v1::KeyframeStatus>* states = nullptr);
  grpc::Status OpenNewSession(const std::string& name, SessionCredentials* c);
  void SenderLoop();
  // The current session is finished: save it, open the next one. False when
  // stopping or the server refuses for good.
  bool SwitchSession();
  // One stream from open to end; returns when it ends (false: give up).
  bool RunStream(bool* clean_end);
  void ReaderLoop(grpc::ClientReaderWriter<v1::ClientMessage, v1::ServerMessage>* stream, bool* broken);
  void OnMessage(const v1::ServerMessage& m);
  void Acknowledge(uint64_t id);
  std::shared_ptr<const v1::ClientMessage> Encode(const KeyframeUpload& kf, std::string* error) const;
  // Keyframes of the current session: ids below this.
  uint64_t SessionLimitLocked() const { return upcoming.empty() ? UINT64_MAX : upcoming.front().first_id; }
  // The window to write now (members the server holds), or null.
  std::shared_ptr<v1::ClientMessage> WindowToWriteLocked(bool* complete);
  // Nothing of the current session is left to write.
  bool SessionDrainedLocked() const;
  void Emit(std::vector<ClientEvent>* events);
  std::string GrpcError(const std::string& what, const grpc::Status& s) const {
    return DescribeCallError(what, s, opt.security);
  }
};

std::shared_ptr<const v1::ClientMessage> MappingClient::Impl::Encode(const KeyframeUpload& kf,
                                                                     std::string* error) const {
  auto msg = std::make_shared<v1::ClientMessage>();
  v1::Keyframe* k = msg->mutable_keyframe();
  k->set_id(kf.id);
  k->set_timestamp(kf.timestamp);
  auto jpeg = service::EncodeJpeg(*kf.image, opt.jpeg_quality);
  if (!jpeg.ok()) {
    *error = "keyframe " + std::to_string(kf.id) + ": " + jpeg.status().message();
    return nullptr;
  }
  v1::EncodedImage* img = k->mutable_image();
  img->set_codec(v1::EncodedImage::CODEC_JPEG);
  img->set_data(std::move(*jpeg));
  img->set_width(uint32_t(kf.image->width()));
  img->set_height(uint32_t(kf.image->height()));
  PoseToProto(kf.T_world_cam, k->mutable_pose());
  k->mutable_brightness()->set_a(kf.affine_a);
  k->mutable_brightness()->set_b(kf.affine_b);
  if (std::isfinite(kf.mean_sparse_depth) && kf.mean_sparse_depth > 0) k->set_mean_sparse_depth(kf.mean_sparse_depth);
  if (kf.sensor_depth && !kf.sensor_depth->empty()) {
    auto png = service::EncodePng16(service::DepthToU16(*kf.sensor_depth, opt.depth_png_scale));
    if (!png.ok()) {
      *error = "keyframe " + std::to_string(kf.id) + " depth: " + png.status().message();
      return nullptr;
    }
    v1::DepthImage* d = k->mutable_sensor_depth();
    d->set_png16(std::move(*png));
    d->set_scale(opt.depth_png_scale);
    d->set_width(uint32_t(kf.sensor_depth->width()));
    d->set_height(uint32_t(kf.sensor_depth->height()));
  }
  return msg;
}

grpc::Status MappingClient::Impl::LoadSession(SessionCredentials* c, std::vector<uint64_t>* acks,
                                              std::vector<v1::KeyframeStatus>* states) {
  grpc::ClientContext ctx;
  ctx.AddMetadata(kTokenKey, c->token);
  ctx.set_deadline(std::chrono::system_clock::now() + std::chrono::milliseconds(int64_t(opt.rpc_timeout_s * 1e3)));
  v1::LoadSessionRequest req;
  req.set_session_id(c->session_id);
  v1::OpenSessionResponse resp;
  grpc::Status s = stub->LoadSession(&ctx, req, &resp);
  if (!s.ok()) return s;
  c->token = resp.token();
  c->viewer_token = resp.viewer_token();
  acks->assign(resp.acknowledged_keyframes().begin(), resp.acknowledged_keyframes().end());
  if (states) states->assign(resp.keyframe_states().begin(), resp.keyframe_states().end());
  return s;
}

grpc::Status MappingClient::Impl::OpenNewSession(const std::string& name, SessionCredentials* c) {
  grpc::ClientContext ctx;
  ctx.set_deadline(std::chrono::system_clock::now() + std::chrono::milliseconds(int64_t(opt.rpc_timeout_s * 1e3)));
  v1::OpenSessionRequest req;
  req.set_client_name(name);
  CameraToProto(camera, req.mutable_camera());
  req.mutable_map()->set_voxel_size(float(opt.voxel_size));
  req.set_protocol_version(kProtocolVersion);
  v1::OpenSessionResponse resp;
  grpc::Status s = stub->OpenSession(&ctx, req, &resp);
  if (!s.ok()) return s;
  c->session_id = resp.session_id();
  c->token = resp.token();
  c->viewer_token = resp.viewer_token();
  return s;
}

void MappingClient::Impl::Acknowledge(uint64_t id) {
  acknowledged.insert(id);
  auto it = pending.find(id);
  if (it == pending.end()) return;
  // The rate was met: the next refusal chain starts from half this one's
  // last delay (or decays towards the first back-off).
  const double learnt = it->second.refusals > 0 ? it->second.last_delay_s / 2 : retry_first_s / 2;
  retry_first_s = std::max(opt.retry_backoff_s, learnt);
  pending.erase(it);
  ++st.keyframes_acknowledged;
}

void MappingClient::Impl::Emit(std::vector<ClientEvent>* events) {
  EventCallback cb;
  {
    std::lock_guard<std::mutex> lock(mutex);
    cb = event_cb;
  }
  if (cb) {
    for (const ClientEvent& e : *events) cb(e);
  }
  events->clear();
}

void MappingClient::Impl::OnMessage(const v1::ServerMessage& m) {
  std::unique_lock<std::mutex> lock(mutex);
  st.bytes_down += m.ByteSizeLong();
  if (m.has_status()) {
    const v1::KeyframeStatus& s = m.status();
    const uint64_t id = s.keyframe_id();
    // A refusal that passes (retry_after_s > 0) of a window or marginalisation
    // notice: the message was dropped, nothing about its keyframe is final.
    const bool refused_for_now = s.code() == v1::KeyframeStatus::CODE_ERROR && s.retry_after_s() > 0 &&
                                 !(pending.count(id) && pending.at(id).sent_on_stream);
    if (s.code() != v1::KeyframeStatus::CODE_RECEIVED && !refused_for_now) unanswered.erase(id);
    const bool map_status = s.code() == v1::KeyframeStatus::CODE_FUSED || s.code() == v1::KeyframeStatus::CODE_SKIPPED ||
                            (s.code() == v1::KeyframeStatus::CODE_ERROR && !pending.count(id) && !refused_for_now);
    if (map_status && final_status.insert(id).second) st.keyframes_with_final_status = final_status.size();
    std::optional<ClientEvent> event;
    switch (s.code()) {
      case v1::KeyframeStatus::CODE_RECEIVED:
        Acknowledge(id);
        break;
      case v1::KeyframeStatus::CODE_FUSED:
        ++st.fused;
        break;
      case v1::KeyframeStatus::CODE_SKIPPED:
        ++st.skipped;
        break;
      case v1::KeyframeStatus::CODE_ERROR: {
        auto it = pending.find(id);
        const int code = s.error_code();
        if (it != pending.end() && it->second.sent_on_stream && code != int(grpc::StatusCode::NOT_FOUND)) {
          // About the keyframe message itself.
          Pending& p = it->second;
          p.sent_on_stream = false;
          if (code == int(grpc::StatusCode::ALREADY_EXISTS)) {
            Acknowledge(id);
          } else if (s.retry_after_s() > 0 || code == int(grpc::StatusCode::RESOURCE_EXHAUSTED)) {
            // It passes (over the session's byte rate, a full server queue).
            // Kept, and written again after the server's retry_after_s (at
            // least retry_backoff_s); from a server older than the field
            // (RESOURCE_EXHAUSTED without it) after our own back-off. Later
            // keyframes wait (ids must reach the server in order).
            const double delay =
                s.retry_after_s() > 0 ? std::max(s.retry_after_s(), opt.retry_backoff_s)
                : p.refusals == 0     ? retry_first_s
                                      : std::min(opt.max_retry_backoff_s, 2 * p.last_delay_s);
            ++p.refusals;
            p.last_delay_s = delay;
            p.retry_at = Clock::now() + std::chrono::duration_cast<Clock::duration>(
                                            std::chrono::duration<double>(delay));
            ++st.keyframe_refusals;
            st.retry_delay_s_last = delay;
            st.retry_delay_s_max = std::max(st.retry_delay_s_max, delay);
            event = ClientEvent{ClientEvent::Kind::kKeyframeRetry, id, p.refusals, delay, s.message(), creds,
                                s.retry_after_s()};
          } else {
            // Bad input: resending the same bytes cannot help.
            ++st.keyframes_rejected;
            st.last_error = "keyframe " + std::to_string(id) + ": " + s.message();
            pending.erase(it);
            event = ClientEvent{ClientEvent::Kind::kKeyframeRejected, id, 0, 0, s.message(), creds, 0};
          }
        } else if (refused_for_now) {
          // A window (named by its reference) or a marginalisation notice
          // (by its first id) found the server's queue full. Windows are
          // latest wins: the newest written goes again unless a newer one
          // did meanwhile. The id may name both kinds; both resends are
          // harmless on the server (an "already fused" answer, ids
          // marginalised twice).
          const double delay = std::max(s.retry_after_s(), opt.retry_backoff_s);
          const auto at = Clock::now() + std::chrono::duration_cast<Clock::duration>(std::chrono::duration<double>(delay));
          auto u = unanswered.find(id);
          if (u != unanswered.end()) ++st.window_refusals;
          if (u != unanswered.end() && std::next(u) == unanswered.end()) {
            u->second.queued = true;
            u->second.retry_at = at;
            event = ClientEvent{ClientEvent::Kind::kWindowRetry, id, 0, delay, s.message(), creds, s.retry_after_s()};
          }
          auto mw = marginalized_written.find(id);
          if (mw != marginalized_written.end()) {
            marginalized.insert(mw->second.begin(), mw->second.end());
            marginalized_retry_at = std::max(marginalized_retry_at, at);
            marginalized_written.erase(mw);
            ++st.marginalized_refusals;
          }
        } else {
          ++st.errors;
          st.last_error = "keyframe " + std::to_string(id) + ": " + s.message();
        }
        break;
      }
      default:
        break;
    }
    cv.notify_all();
    EventCallback cb = event_cb;
    lock.unlock();
    if (event && cb) cb(*event);
    return;
  }
  if (m.has_rendered_depth()) {
    const v1::RenderedDepth& r = m.rendered_depth();
    ++st.depths_received;
    auto asked = depth_asked.find(r.keyframe_id());
    if (asked != depth_asked.end()) {
      st.depth_rtt_ms_last = 1e3 * SecondsSince(asked->second);
      rtt_sum_ms += st.depth_rtt_ms_last;
      st.depth_rtt_ms_mean = rtt_sum_ms / double(st.depths_received);
      depth_asked.erase(depth_asked.begin(), std::next(asked));
    }
    DepthCallback cb = depth_cb;
    lock.unlock();
    if (!cb) return;
    auto raw = service::DecodePng16(r.depth().png16());
    SE3 T;
    if (!raw.ok() || !(r.depth().scale() > 0) || raw->width() != camera.width || raw->height() != camera.height ||
        !PoseFromProto(r.pose(), &T)) {
      std::lock_guard<std::mutex> l(mutex);
      ++st.errors;
      st.last_error = "bad RenderedDepth for keyframe " + std::to_string(r.keyframe_id());
      return;
    }
    cb(r.keyframe_id(), T, service::U16ToDepth(*raw, r.depth().scale()));
  }
}

void MappingClient::Impl::ReaderLoop(grpc::ClientReaderWriter<v1::ClientMessage, v1::ServerMessage>* stream,
                                     bool* broken) {
  v1::ServerMessage m;
  while (stream->Read(&m)) {
    OnMessage(m);
    m.Clear();
  }
  std::lock_guard<std::mutex> lock(mutex);
  *broken = true;
  cv.notify_all();
}

std::shared_ptr<v1::ClientMessage> MappingClient::Impl::WindowToWriteLocked(bool* complete) {
  *complete = true;
  if (!window) return nullptr;
  auto m = std::make_shared<v1::ClientMessage>();
  for (const WindowMemberPose& w : *window) {
    if (!acknowledged.count(w.keyframe_id)) {
      // Still on its way (in flight or waiting for a retry): not yet.
      // Neither held nor pending: rejected or dropped, left out for good.
      if (pending.count(w.keyframe_id)) *complete = false;
      continue;
    }
    v1::WindowUpdate::Member* mb = m->mutable_window()->add_members();
    mb->set_keyframe_id(w.keyframe_id);
    PoseToProto(w.T_world_cam, mb->mutable_pose());
    mb->mutable_brightness()->set_a(w.affine_a);
    mb->mutable_brightness()->set_b(w.affine_b);
  }
  const int n = m->window().members_size();
  if (n == 0) {
    if (*complete) window.reset();  // nothing the server will ever hold
    return nullptr;
  }
  // Without all its members, only once it brings the server a newer
  // keyframe than the last window did (a reference that moves on).
  if (!*complete && m->window().members(n - 1).keyframe_id() <= window_written_newest) return nullptr;
  return m;
}

bool MappingClient::Impl::SessionDrainedLocked() const {
  const uint64_t limit = SessionLimitLocked();
  if (!pending.empty() && pending.begin()->first < limit) return false;
  for (const auto& [id, u] : unanswered) {
    if (u.queued) return false;
  }
  // Marginalised ids still pending keep `pending` non-empty; the rest are
  // written (or dropped) before the window.
  return marginalized.empty() && !window.has_value();
}

bool MappingClient::Impl::RunStream(bool* clean_end) {
  *clean_end = false;
  grpc::ClientContext ctx;
  std::string session_id;
  {
    std::lock_guard<std::mutex> lock(mutex);
    ctx.AddMetadata(kTokenKey, creds.token);
    session_id = creds.session_id;
    for (auto& [id, p] : pending) p.sent_on_stream = false;
    for (auto& [id, u] : unanswered) {
      u.queued = u.resends < 3;
      u.retry_at.reset();
    }
    marginalized_written.clear();
    marginalized_retry_at = {};
    window_written_newest = 0;  // the window may not have reached the server
    live_ctx = &ctx;
  }
  auto stream = stub->Track(&ctx);
  v1::ClientMessage first;
  first.set_session_id(session_id);
  bool broken = false;
  bool ok = stream->Write(first);
  std::thread reader;
  if (ok) {
    reader = std::thread([&] { ReaderLoop(stream.get(), &broken); });
    {
      std::lock_guard<std::mutex> lock(mutex);
      st.connected = true;
    }
  }
  bool half_closed = false;
  while (ok) {
    std::shared_ptr<const v1::ClientMessage> msg;
    {
      std::unique_lock<std::mutex> lock(mutex);
      if (stopping || broken) break;
      const uint64_t limit = SessionLimitLocked();
      const auto now = Clock::now();
      std::optional<Clock::time_point> wake;  // a retry comes due
      // The current session's oldest keyframe: the only one that may be
      // written (one in flight, in id order).
      Pending* next = nullptr;
      if (!pending.empty() && pending.begin()->first < limit) {
        Pending& p = pending.begin()->second;
        if (!p.sent_on_stream) {
          if (now >= p.retry_at) next = &p;
          else wake = p.retry_at;
        }
      }
      // Encoding happens once, outside the lock (the VO keeps adding); a
      // keyframe waiting behind a retry is encoded meanwhile, so that the
      // store holds compressed bytes rather than images.
      Pending* encode = next != nullptr && !next->encoded ? next : nullptr;
      if (encode == nullptr && next == nullptr) {
        for (auto& [id, p] : pending) {
          if (!p.encoded && id < limit) {
            encode = &p;
            break;
          }
        }
      }
      if (encode != nullptr) {
        KeyframeUpload copy = encode->upload;
        const uint64_t id = copy.id;
        lock.unlock();
        std::string error;
        auto encoded = Encode(copy, &error);
        lock.lock();
        auto it = pending.find(id);
        if (it == pending.end()) continue;
        if (!encoded) {
          ++st.keyframes_rejected;
          st.last_error = error;
          pending.erase(it);
          std::vector<ClientEvent> events{ClientEvent{ClientEvent::Kind::kKeyframeRejected, id, 0, 0, error, creds, 0}};
          lock.unlock();
          Emit(&events);
          continue;
        }
        it->second.encoded = encoded;
        it->second.upload.image.reset();  // the encoded bytes are kept for resending
        it->second.upload.sensor_depth.reset();
        continue;  // decide again: the world may have moved meanwhile
      }
      bool window_complete = true;
      std::shared_ptr<v1::ClientMessage> w;
      auto u = unanswered.end();
      for (auto it = unanswered.begin(); it != unanswered.end(); ++it) {
        Unanswered& e = it->second;
        if (!e.queued) continue;
        if (e.retry_at && std::next(it) != unanswered.end()) {
          e.queued = false;  // refused for now, and a newer window went out since: that one wins
          e.retry_at.reset();
          continue;
        }
        if (e.retry_at && now < *e.retry_at) {
          wake = wake ? std::min(*wake, *e.retry_at) : *e.retry_at;
          continue;
        }
        u = it;
        break;
      }
      const bool marginalized_due = now >= marginalized_retry_at;
      if (!marginalized_due && !marginalized.empty()) {
        wake = wake ? std::min(*wake, marginalized_retry_at) : marginalized_retry_at;
      }
      if (next != nullptr) {
        next->sent_on_stream = true;
        if (next->writes > 0) ++st.keyframes_resent;
        if (next->refusals > 0) ++st.keyframes_retried;
        ++next->writes;
        msg = next->encoded;
        ++st.keyframes_written;
      } else if (u != unanswered.end()) {
        u->second.queued = false;
        if (u->second.retry_at) {
          u->second.retry_at.reset();
          ++st.windows_retried;
        } else {
          ++u->second.resends;
          ++st.windows_resent;
        }
        msg = u->second.window;
      } else if (marginalized_due &&
                 std::any_of(marginalized.begin(), marginalized.end(),
                             [&](uint64_t id) { return acknowledged.count(id) || !pending.count(id); })) {
        // Ids the server holds go out; pending ones wait for their
        // acknowledgement; ids it will never hold are dropped.
        auto m = std::make_shared<v1::ClientMessage>();
        for (auto it = marginalized.begin(); it != marginalized.end();) {
          if (acknowledged.count(*it)) {
            m->mutable_marginalized()->add_keyframe_ids(*it);
            it = marginalized.erase(it);
          } else if (!pending.count(*it)) {
            it = marginalized.erase(it);
          } else {
            ++it;
          }
        }
        if (m->marginalized().keyframe_ids_size() == 0) continue;
        const auto& ids = m->marginalized().keyframe_ids();
        marginalized_written[ids[0]].assign(ids.begin(), ids.end());
        marginalized_sent.insert(ids.begin(), ids.end());
        while (marginalized_written.size() > 64) marginalized_written.erase(marginalized_written.begin());
        msg = m;
      } else if ((w = WindowToWriteLocked(&window_complete))) {
        const int n = w->window().members_size();
        window_written_newest = w->window().members(n - 1).keyframe_id();
        if (window_complete) {
          window.reset();
          ++st.windows_written;
        } else {
          ++st.windows_written_partial;
        }
        unanswered[w->window().members(n >= 2 ? n - 2 : 0).keyframe_id()] = Unanswered{w, 0, false, std::nullopt};
        while (unanswered.size() > 64) unanswered.erase(unanswered.begin());
        msg = w;
      } else if ((finishing || !upcoming.empty()) && !half_closed && SessionDrainedLocked()) {
        half_closed = true;
        lock.unlock();
        stream->WritesDone();
        lock.lock();
        // Wait for the server to finish its work and end the stream.
        cv.wait(lock, [&] { return stopping || broken; });
        break;
      } else {
        if (wake) cv.wait_until(lock, *wake);
        else cv.wait(lock);
        continue;
      }
      st.bytes_up += msg->ByteSizeLong();
    }
    if (!stream->Write(*msg)) ok = false;
  }
  if (!broken) ctx.TryCancel();
  if (reader.joinable()) reader.join();
  grpc::Status status = stream->Finish();
  std::lock_guard<std::mutex> lock(mutex);
  live_ctx = nullptr;
  st.connected = false;
  if (half_closed && status.ok()) {
    *clean_end = true;
    return true;
  }
  if (stopping) return false;
  st.last_error = GrpcError("Track", status);
  // Errors that retrying cannot fix end the client.
  switch (status.error_code()) {
    case grpc::StatusCode::UNAUTHENTICATED:
    case grpc::StatusCode::INVALID_ARGUMENT:
      return false;
    default:
      return true;
  }
}

bool MappingClient::Impl::SwitchSession() {
  SessionCredentials done;
  NextSession next;
  size_t number = 0;
  {
    std::lock_guard<std::mutex> lock(mutex);
    done = creds;
    next = upcoming.front().next;
    number = all_sessions.size() + 1;
  }
  std::vector<ClientEvent> events;
  // The finished map on disk; the session stays open for its viewers.
  {
    grpc::ClientContext ctx;
    ctx.AddMetadata(kTokenKey, done.token);
    ctx.set_deadline(std::chrono::system_clock::now() + std::chrono::milliseconds(int64_t(opt.rpc_timeout_s * 1e3)));
    v1::SessionRef ref;
    ref.set_session_id(done.session_id);
    v1::SaveSessionResponse resp;
    grpc::Status s = stub->SaveSession(&ctx, ref, &resp);
    events.push_back(ClientEvent{ClientEvent::Kind::kSessionSaved, 0, 0, 0,
                                 s.ok() ? resp.saved_path() : GrpcError("SaveSession", s), done, 0});
  }
  Emit(&events);
  const std::string name = next.client_name.empty() ? opt.client_name + "-" + std::to_string(number) : next.client_name;
  double backoff = opt.initial_backoff_s;
  for (;;) {
    SessionCredentials c;
    std::vector<uint64_t> acks;
    std::vector<v1::KeyframeStatus> states;
    grpc::Status s;
    if (next.resume) {
      c = *next.resume;
      s = LoadSession(&c, &acks, &states);
      if (s.error_code() == grpc::StatusCode::NOT_FOUND || s.error_code() == grpc::StatusCode::PERMISSION_DENIED ||
          s.error_code() == grpc::StatusCode::DATA_LOSS) {
        next.resume.reset();  // the server lost it: a new session instead
        c = {};
        s = OpenNewSession(name, &c);
      }
    } else {
      s = OpenNewSession(name, &c);
    }
    std::unique_lock<std::mutex> lock(mutex);
    if (!s.ok()) {
      st.last_error = GrpcError(next.resume ? "LoadSession" : "OpenSession", s);
      // Final refusals as on resume (NOT_FOUND, PERMISSION_DENIED and
      // DATA_LOSS of a resume already fell back to a new session above).
      if (ResumeRefusalIsFinal(s.error_code())) return false;
      cv.wait_for(lock, std::chrono::duration<double>(backoff), [&] { return stopping; });
      backoff = std::min(opt.max_backoff_s, backoff * 2);
      if (stopping) return false;
      continue;
    }
    creds = c;
    all_sessions.push_back(c);
    ++st.sessions;
    for (uint64_t id : acks) Acknowledge(id);
    for (const v1::KeyframeStatus& k : states) {
      if (final_status.insert(k.keyframe_id()).second) st.keyframes_with_final_status = final_status.size();
    }
    Upcoming u = std::move(upcoming.front());
    upcoming.pop_front();
    // The previous stream ended cleanly: every window was answered.
    unanswered.clear();
    window = std::move(u.window);
    window_written_newest = 0;
    marginalized = std::move(u.marginalized);
    marginalized_sent.clear();
    session_credentials_cb = next.on_credentials;
    CredentialsCallback cb = next.on_credentials ? next.on_credentials : credentials_cb;
    cv.notify_all();
    lock.unlock();
    if (cb) cb(c);
    events.push_back(ClientEvent{ClientEvent::Kind::kSessionStarted, 0, 0, 0, name, c, 0});
    Emit(&events);
    return true;
  }
}

void MappingClient::Impl::SenderLoop() {
  double backoff = opt.initial_backoff_s;
  bool first = true;
  for (;;) {
    if (!first) {
      // Resume: the server may have restarted (LoadSession loads it back and
      // issues new tokens) or only the stream dropped.
      SessionCredentials c;
      {
        std::lock_guard<std::mutex> lock(mutex);
        c = creds;
      }
      std::vector<uint64_t> acks;
      std::vector<v1::KeyframeStatus> states;
      grpc::Status s = LoadSession(&c, &acks, &states);
      if (!s.ok()) {
        std::unique_lock<std::mutex> lock(mutex);
        st.last_error = GrpcError("LoadSession", s);
        // Refusals that retrying cannot change end the client at once (the
        // rule of keyframe refusals: RESOURCE_EXHAUSTED, e.g. no room on the
        // server's GPUs or its session limit, and UNAVAILABLE pass; a
        // FAILED_PRECONDITION, e.g. a saved map over the server's
        // session.max_blocks, is the server's configuration and stays).
        const bool fatal = ResumeRefusalIsFinal(s.error_code());
        if (fatal) {
          finished = true;
          finish_status = FailedPrecondition("cannot resume session " + c.session_id + ": " + st.last_error);
          cv.notify_all();
          return;
        }
        cv.wait_for(lock, std::chrono::duration<double>(backoff), [&] { return stopping; });
        backoff = std::min(opt.max_backoff_s, backoff * 2);
        if (stopping) return;
        continue;
      }
      CredentialsCallback cb;
      bool changed = false;
      {
        std::lock_guard<std::mutex> lock(mutex);
        changed = c.token != creds.token;
        creds = c;
        for (SessionCredentials& known : all_sessions) {
          if (known.session_id == c.session_id) known = c;
        }
        for (uint64_t id : acks) Acknowledge(id);
        for (const v1::KeyframeStatus& k : states) {
          if (final_status.insert(k.keyframe_id()).second) st.keyframes_with_final_status = final_status.size();
          // A fused reference's answer was lost, not its work: no resend.
          if (k.code() == v1::KeyframeStatus::CODE_FUSED) unanswered.erase(k.keyframe_id());
        }
        // Notices written before: again, for the keyframes the server holds
        // (a notice naming one it lacks would be refused as a whole).
        const std::set<uint64_t> held(acks.begin(), acks.end());
        for (uint64_t id : marginalized_sent) {
          if (held.count(id) && marginalized.insert(id).second) ++st.marginalized_resent;
        }
        cb = session_credentials_cb ? session_credentials_cb : credentials_cb;
      }
      if (changed && cb) cb(c);
    }
    first = false;
    const auto t0 = Clock::now();
    bool clean = false;
    const bool again = RunStream(&clean);
    std::unique_lock<std::mutex> lock(mutex);
    if (clean && !upcoming.empty() && !stopping) {
      // A map ended (the VO reset): the next session takes over.
      lock.unlock();
      if (!SwitchSession()) {
        lock.lock();
        finished = true;
        if (!stopping) finish_status = FailedPrecondition("cannot open the next session: " + st.last_error);
        cv.notify_all();
        return;
      }
      first = true;  // a fresh (or freshly resumed) session: no LoadSession
      backoff = opt.initial_backoff_s;
      continue;
    }
    if (clean) {
      finished = true;
      finish_status = Status::Ok();
      cv.notify_all();
      return;
    }
    if (!again || stopping) {
      finished = true;
      if (!stopping) finish_status = FailedPrecondition(st.last_error);
      cv.notify_all();
      return;
    }
    ++st.reconnects;
    if (SecondsSince(t0) > 5.0) backoff = opt.initial_backoff_s;  // it had been up for a while
    cv.wait_for(lock, std::chrono::duration<double>(backoff), [&] { return stopping; });
    backoff = std::min(opt.max_backoff_s, backoff * 2);
    if (stopping) return;
  }
}

// ======================================================== MappingClient ===

MappingClient::MappingClient(std::unique_ptr<Impl> impl) : impl_(std::move(impl)) {}

MappingClient::~MappingClient() {
  {
    std::lock_guard<std::mutex> lock(impl_->mutex);
    impl_->stopping = true;
    if (impl_->live_ctx) impl_->live_ctx->TryCancel();
  }
  impl_->cv.notify_all();
  if (impl_->sender.joinable()) impl_->sender.join();
}

StatusOr<std::unique_ptr<MappingClient>> MappingClient::Create(const ClientOptions& options,
                                                               const PinholeCamera& camera) {
  TANDEM_RETURN_IF_ERROR(options.Validate());
  if (camera.width <= 0 || camera.height <= 0) return InvalidArgument("camera size must be positive");
  auto impl = std::make_unique<Impl>();
  impl->opt = options;
  impl->camera = camera;
  impl->retry_first_s = options.retry_backoff_s;
  grpc::ChannelArguments args;
  args.SetMaxReceiveMessageSize(options.max_receive_message_bytes);
  args.SetInt(GRPC_ARG_KEEPALIVE_TIME_MS, 10000);
  args.SetInt(GRPC_ARG_KEEPALIVE_TIMEOUT_MS, 5000);
  // Reconnect quickly once the server is back (our own back-off paces calls).
  args.SetInt(GRPC_ARG_INITIAL_RECONNECT_BACKOFF_MS, 100);
  args.SetInt(GRPC_ARG_MAX_RECONNECT_BACKOFF_MS, int(options.max_backoff_s * 1000));
  if (options.channel) {
    impl->channel = options.channel;
  } else {
    TANDEM_ASSIGN_OR_RETURN(impl->channel, MakeChannel(options.server_address, options.security, args));
  }
  impl->stub = v1::Mapping::NewStub(impl->channel);
  return std::unique_ptr<MappingClient>(new MappingClient(std::move(impl)));
}

Status MappingClient::Open(const SessionCredentials* resume) {
  Impl& d = *impl_;
  SessionCredentials c;
  std::vector<uint64_t> acks;
  std::vector<v1::KeyframeStatus> states;
  if (resume != nullptr) {
    c = *resume;
    grpc::Status s = d.LoadSession(&c, &acks, &states);
    if (!s.ok()) return FailedPrecondition(d.GrpcError("LoadSession " + c.session_id, s));
  } else {
    grpc::Status s = d.OpenNewSession(d.opt.client_name, &c);
    if (!s.ok()) return FailedPrecondition(d.GrpcError("OpenSession", s));
  }
  std::lock_guard<std::mutex> lock(d.mutex);
  d.creds = c;
  d.all_sessions = {c};
  d.acked_at_open = acks;
  for (uint64_t id : acks) d.Acknowledge(id);
  for (const v1::KeyframeStatus& k : states) d.final_status.insert(k.keyframe_id());
  d.st.keyframes_with_final_status = d.final_status.size();
  return Status::Ok();
}

SessionCredentials MappingClient::credentials() const {
  std::lock_guard<std::mutex> lock(impl_->mutex);
  return impl_->creds;
}

std::vector<SessionCredentials> MappingClient::sessions() const {
  std::lock_guard<std::mutex> lock(impl_->mutex);
  return impl_->all_sessions;
}

std::vector<uint64_t> MappingClient::acknowledged_at_open() const {
  std::lock_guard<std::mutex> lock(impl_->mutex);
  return impl_->acked_at_open;
}

void MappingClient::SetEventCallback(EventCallback callback) {
  std::lock_guard<std::mutex> lock(impl_->mutex);
  impl_->event_cb = std::move(callback);
}

void MappingClient::SetDepthCallback(DepthCallback callback) {
  std::lock_guard<std::mutex> lock(impl_->mutex);
  impl_->depth_cb = std::move(callback);
}

void MappingClient::SetCredentialsCallback(CredentialsCallback callback) {
  std::lock_guard<std::mutex> lock(impl_->mutex);
  impl_->credentials_cb = std::move(callback);
}

void MappingClient::Start() {
  std::lock_guard<std::mutex> lock(impl_->mutex);
  if (impl_->started) return;
  impl_->started = true;
  Impl* d = impl_.get();
  impl_->sender = std::thread([d] { d->SenderLoop(); });
}

void MappingClient::AddKeyframe(KeyframeUpload kf) {
  Impl& d = *impl_;
  std::lock_guard<std::mutex> lock(d.mutex);
  if (d.any_added && kf.id <= d.newest_added) return;  // the VO re-announced a keyframe
  d.any_added = true;
  d.newest_added = kf.id;
  d.added_since_boundary = true;
  if (d.acknowledged.count(kf.id)) {
    ++d.st.keyframes_already_stored;
    return;
  }
  if (!kf.image || kf.image->width() != d.camera.width || kf.image->height() != d.camera.height) {
    ++d.st.keyframes_rejected;
    d.st.last_error = "keyframe " + std::to_string(kf.id) + ": image missing or not the camera's size";
    return;
  }
  ++d.st.keyframes_added;
  if (d.pending.size() >= d.opt.max_pending_keyframes) {
    d.st.last_error = "keyframe " + std::to_string(d.pending.begin()->first) + " dropped: " +
                      std::to_string(d.pending.size()) + " keyframes wait for the server (max_pending_keyframes)";
    d.pending.erase(d.pending.begin());
    ++d.st.keyframes_dropped;
  }
  const uint64_t id = kf.id;
  d.pending[id].upload = std::move(kf);
  d.cv.notify_all();
}

void MappingClient::UpdateWindow(std::vector<WindowMemberPose> members) {
  if (members.empty()) return;
  Impl& d = *impl_;
  std::lock_guard<std::mutex> lock(d.mutex);
  ++d.st.windows_added;
  d.depth_asked[members.back().keyframe_id] = Clock::now();
  while (d.depth_asked.size() > 64) d.depth_asked.erase(d.depth_asked.begin());
  // The newest session's slot (a window of the next map waits there while
  // the previous session is finished).
  auto& slot = d.upcoming.empty() ? d.window : d.upcoming.back().window;
  if (slot) ++d.st.windows_coalesced;
  slot = std::move(members);
  d.cv.notify_all();
}

void MappingClient::Marginalize(const std::vector<uint64_t>& ids) {
  if (ids.empty()) return;
  Impl& d = *impl_;
  std::lock_guard<std::mutex> lock(d.mutex);
  (d.upcoming.empty() ? d.marginalized : d.upcoming.back().marginalized).insert(ids.begin(), ids.end());
  d.cv.notify_all();
}

void MappingClient::StartNewSession(NextSession next) {
  Impl& d = *impl_;
  std::lock_guard<std::mutex> lock(d.mutex);
  if (!d.added_since_boundary) return;  // an empty map: nothing to keep apart
  d.added_since_boundary = false;
  d.upcoming.push_back(Impl::Upcoming{d.newest_added + 1, std::move(next), std::nullopt, {}});
  d.cv.notify_all();
}

Status MappingClient::Finish(double timeout_s) {
  Impl& d = *impl_;
  std::unique_lock<std::mutex> lock(d.mutex);
  if (!d.started) return FailedPrecondition("Finish before Start");
  d.finishing = true;
  d.cv.notify_all();
  const bool done = d.cv.wait_for(lock, std::chrono::duration<double>(timeout_s), [&] { return d.finished; });
  if (!done) {
    return ResourceExhausted("not finished after " + std::to_string(timeout_s) + " s: " +
                             std::to_string(d.pending.size()) + " keyframes unacknowledged; " + d.st.last_error);
  }
  return d.finish_status;
}

ClientStats MappingClient::stats() const {
  std::lock_guard<std::mutex> lock(impl_->mutex);
  ClientStats s = impl_->st;
  s.pending_keyframes = impl_->pending.size();
  return s;
}

}  // namespace tandem::net
