#include "tandem/service/session.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <iomanip>
#include <random>
#include <sstream>

#include "tandem/common/io.h"
#include "tandem/common/parallel.h"
#include "tandem/service/image_codec.h"
#include "tandem/service/wire.h"

namespace tandem::service {
namespace fs = std::filesystem;

namespace {
constexpr int kFileFormatVersion = 1;

grpc::Status Error(grpc::StatusCode code, std::string message) { return grpc::Status(code, std::move(message)); }

using Clock = std::chrono::steady_clock;
double MsSince(Clock::time_point t) { return std::chrono::duration<double, std::milli>(Clock::now() - t).count(); }
double SteadySeconds() { return std::chrono::duration<double>(Clock::now().time_since_epoch()).count(); }

std::string KfName(uint64_t id) { return "kf " + std::to_string(id); }
// Limits in messages: exact bytes ("64000000 bytes"), seconds with 3 decimals.
std::string FormatBytes(double bytes) {
  char buf[48];
  std::snprintf(buf, sizeof buf, "%.0f bytes", bytes);
  return buf;
}
std::string FormatSeconds(double s) {
  char buf[48];
  std::snprintf(buf, sizeof buf, "%.3f s", s);
  return buf;
}

// <dir>/map_states.txt: "id code message" per keyframe skipped or in error.
std::string MapStatesText(const std::map<uint64_t, v1::KeyframeStatus>& states) {
  std::ostringstream out;
  for (const auto& [id, st] : states) {
    std::string message = st.message().substr(0, 512);
    for (char& c : message) {
      if (static_cast<unsigned char>(c) < 0x20) c = ' ';
    }
    out << id << " " << int(st.code()) << " " << st.error_code() << " " << message << "\n";
  }
  return out.str();
}

Status ParseMapStates(const std::string& text, const std::string& path, std::map<uint64_t, v1::KeyframeStatus>* out) {
  std::istringstream in(text);
  std::string line;
  int line_no = 0;
  while (std::getline(in, line)) {
    ++line_no;
    if (line.empty()) continue;
    std::istringstream ls(line);
    uint64_t id = 0;
    int code = 0, error_code = 0;
    if (!(ls >> id >> code >> error_code) ||
        (code != v1::KeyframeStatus::CODE_SKIPPED && code != v1::KeyframeStatus::CODE_ERROR)) {
      return DataLoss(path + ":" + std::to_string(line_no) + ": malformed line");
    }
    std::string message;
    std::getline(ls, message);
    if (!message.empty() && message[0] == ' ') message.erase(0, 1);
    v1::KeyframeStatus& st = (*out)[id];
    st.set_keyframe_id(id);
    st.set_code(v1::KeyframeStatus::Code(code));
    st.set_error_code(error_code);
    st.set_message(message);
  }
  return Status::Ok();
}

// Depth scale for rendered depth: TUM's 5000 when max_depth fits, else the
// largest integer scale that does.
double RenderScale(float max_depth) { return std::min(5000.0, std::floor(65535.0 / std::max(1e-3f, max_depth))); }

// Depth ray-cast at a reduced size (PinholeCamera::Resized of the camera)
// brought back to width x height: bilinear where the four nearest samples
// agree within 2 % (a smooth surface), else the nearest sample, so depth
// is never blended across an edge or with a missing sample.
DepthMap UpsampleDepth(const DepthMap& low, int width, int height) {
  DepthMap out(width, height, 0.0f);
  const double sx = double(low.width()) / width, sy = double(low.height()) / height;
  for (int y = 0; y < height; ++y) {
    const double v = (y + 0.5) * sy - 0.5;
    const int v0 = std::clamp(int(std::floor(v)), 0, low.height() - 1), v1 = std::min(v0 + 1, low.height() - 1);
    const float fv = float(std::clamp(v - v0, 0.0, 1.0));
    for (int x = 0; x < width; ++x) {
      const double u = (x + 0.5) * sx - 0.5;
      const int u0 = std::clamp(int(std::floor(u)), 0, low.width() - 1), u1 = std::min(u0 + 1, low.width() - 1);
      const float fu = float(std::clamp(u - u0, 0.0, 1.0));
      const float a = low(u0, v0), b = low(u1, v0), c = low(u0, v1), d = low(u1, v1);
      const float lo = std::min(std::min(a, b), std::min(c, d)), hi = std::max(std::max(a, b), std::max(c, d));
      if (lo > 0 && hi <= 1.02f * lo) {
        out(x, y) = (1 - fv) * ((1 - fu) * a + fu * b) + fv * ((1 - fu) * c + fu * d);
      } else {
        out(x, y) = low(fu < 0.5f ? u0 : u1, fv < 0.5f ? v0 : v1);
      }
    }
  }
  return out;
}

std::string Sanitize(const std::string& s) {
  std::string out = s.substr(0, 256);
  for (char& c : out) {
    if (static_cast<unsigned char>(c) < 0x20) c = ' ';
  }
  return out;
}

MapGpuOptions PlacedMapGpu(const SessionPlacement& p) {
  return MapGpuOptions{p.gpu == kCpuDevice ? 0 : p.gpu, p.reserve_budget};
}
}  // namespace

int ResolveRaycastDownsample(int configured, const PinholeCamera& camera, int fused_width, int fused_height) {
  if (configured > 0) return configured;
  if (fused_width <= 0 || fused_height <= 0) return 1;
  return std::max(1, std::min(camera.width / fused_width, camera.height / fused_height));
}

int Session::FusedDepthWidth(int* height) const {
  if (auto* mvs = dynamic_cast<const CvaMvsNetDepthSource*>(depth_source_.get())) {
    *height = mvs->resampling().camera.height;
    return mvs->resampling().camera.width;
  }
  *height = camera_.height;  // sensor depth: the camera's size
  return camera_.width;
}

double NowUnixSeconds() {
  return std::chrono::duration<double>(std::chrono::system_clock::now().time_since_epoch()).count();
}

std::string RandomHex128() {
  std::random_device rd;  // the OS's CSPRNG (getrandom) on Linux
  std::ostringstream os;
  for (int i = 0; i < 4; ++i) os << std::hex << std::setw(8) << std::setfill('0') << uint32_t(rd());
  return os.str();
}

Status SessionLimits::Validate() const {
  if (max_keyframes < 1) return InvalidArgument("session.max_keyframes must be >= 1");
  if (max_blocks < 0) return InvalidArgument("session.max_blocks must be >= 0");
  if (!(max_bytes_per_s >= 0)) return InvalidArgument("session.max_bytes_per_s must be >= 0");
  if (!(burst_s > 0)) return InvalidArgument("session.burst_s must be > 0");
  if (max_window < 1) return InvalidArgument("session.max_window must be >= 1");
  return Status::Ok();
}

Status MapDefaults::Validate() const {
  Status s = tsdf.Validate();
  if (!s.ok()) return InvalidArgument("map: " + s.message());
  if (map_threads < 1) return InvalidArgument("map.map_threads must be >= 1");
  if (encode_threads < 0) return InvalidArgument("map.encode_threads must be >= 0 (0: all hardware threads)");
  if (!(mesh_min_change_voxels >= 0 && mesh_min_change_voxels <= 8)) {
    return InvalidArgument("map.mesh_min_change_voxels must be in [0, 8] voxels (0: every changed block)");
  }
  if (!(mesh_interval_s >= 0 && mesh_interval_s <= 3600)) {
    return InvalidArgument("map.mesh_interval_s must be in [0, 3600] seconds (0: after every window)");
  }
  if (mesh_steps_per_voxel < 1 || mesh_steps_per_voxel > 4096) {
    return InvalidArgument("map.mesh_steps_per_voxel must be in [1, 4096]");
  }
  if (!(min_confidence >= 0 && min_confidence <= 1)) return InvalidArgument("map.min_confidence must be in [0, 1]");
  if (Status c = consistency.Validate(); !c.ok()) return c;
  if (raycast_downsample < 0 || raycast_downsample > 16) {
    return InvalidArgument("map.raycast_downsample must be in [0, 16] (0 = auto)");
  }
  if (depth_source == DepthSourceKind::kCvaMvsNet) {
    if (Status s = mvs.Validate(); !s.ok()) return s;
  }
  return Status::Ok();
}

const char* DepthSourceKindName(DepthSourceKind kind) {
  return kind == DepthSourceKind::kCvaMvsNet ? "cva_mvsnet" : "sensor";
}

StatusOr<DepthSourceKind> ParseDepthSourceKind(const std::string& name) {
  if (name == "sensor") return DepthSourceKind::kSensor;
  if (name == "cva_mvsnet") return DepthSourceKind::kCvaMvsNet;
  return InvalidArgument("depth_source \"" + name + "\": expected sensor or cva_mvsnet");
}

StatusOr<std::string> PrepareMapDefaults(MapDefaults* d) {
  TANDEM_RETURN_IF_ERROR(d->Validate());
  TANDEM_ASSIGN_OR_RETURN(MapDevice device, ResolveMapDevice(d->device));
  std::string line = std::string("TSDF map on ") + (device == MapDevice::kCuda ? "CUDA (CudaTsdfMap)" : "the CPU (TsdfMap)") +
                     " [map.device " + MapDeviceName(d->device) + "]; depth source " +
                     DepthSourceKindName(d->depth_source);
  if (d->depth_source == DepthSourceKind::kCvaMvsNet) {
    const DepthConsistencyOptions& c = d->consistency;
    line += c.num_views > 0 ? " (fused where " + std::to_string(c.min_consistent_views) + " of the last " +
                                  std::to_string(c.num_views) + " predictions agree within " +
                                  std::to_string(int(std::lround(100 * c.max_relative_difference))) + " %)"
                            : std::string(" (no consistency filter)");
    if (!d->mvs_engine) {
      auto engine = MvsEngine::Create(d->mvs);
      if (!engine.ok()) return Status(engine.status().code(), "depth_source cva_mvsnet: " + engine.status().message());
      d->mvs_engine = std::move(*engine);
    }
    line += ": " + d->mvs_engine->Describe();
  } else {
    line += " (the depth the client sends with each keyframe)";
  }
  return line;
}

Session::Session(Identity identity, const PinholeCamera& camera, const MapDefaults& defaults,
                 const SessionLimits& limits)
    : identity_(std::move(identity)), camera_(camera), defaults_(defaults), limits_(limits) {
  bucket_bytes_ = limits_.max_bytes_per_s * limits_.burst_s;
  bucket_time_s_ = SteadySeconds();  // a wall-clock step must not fill or drain the bucket
  Touch();
}

Status Session::InitDepthSource() {
  if (defaults_.depth_source == DepthSourceKind::kSensor) {
    depth_source_ = std::make_unique<SensorDepthSource>();
    depth_filter_ = DepthConsistencyFilter(DepthConsistencyOptions{0, 1, 0.02});  // measured depth: fused as is
    return Status::Ok();
  }
  if (placement_.mvs_engine) defaults_.mvs_engine = placement_.mvs_engine;
  if (!defaults_.mvs_engine) {
    return FailedPrecondition("depth_source cva_mvsnet: the server has no MVS engine (PrepareMapDefaults not run)");
  }
  TANDEM_ASSIGN_OR_RETURN(std::unique_ptr<CvaMvsNetDepthSource> mvs,
                          CvaMvsNetDepthSource::Create(defaults_.mvs_engine, camera_));
  depth_source_ = std::move(mvs);
  depth_filter_ = DepthConsistencyFilter(defaults_.consistency);
  return Status::Ok();
}

void Session::ResolveDevice() {
  map_options_ = map_->options();
  map_device_name_ = map_->device_name();
  depth_source_name_ = depth_source_->name();
  if (map_->cuda_device() != kCpuDevice) {
    device_ = DeviceName(map_->cuda_device());
  } else if (defaults_.depth_source == DepthSourceKind::kCvaMvsNet && defaults_.mvs_engine &&
             defaults_.mvs_engine->on_cuda()) {
    device_ = defaults_.mvs_engine->device();
  } else {
    device_ = "cpu";
  }
}

StageTotals Session::stage_totals() const {
  std::lock_guard<std::mutex> lock(totals_mutex_);
  return totals_;
}

StatusOr<std::unique_ptr<Session>> Session::Create(Identity identity, const PinholeCamera& camera,
                                                   const v1::MapParameters& req, const MapDefaults& defaults,
                                                   const SessionLimits& limits, const SessionPlacer& place) {
  tsdf::TsdfOptions o = defaults.tsdf;
  auto take = [](float requested, float* field, const char* name) -> Status {
    if (requested == 0) return Status::Ok();
    if (!std::isfinite(requested) || requested < 0) {
      return InvalidArgument(std::string("map.") + name + " must be finite and > 0 (or 0 for the default)");
    }
    *field = requested;
    return Status::Ok();
  };
  TANDEM_RETURN_IF_ERROR(take(req.voxel_size(), &o.voxel_size_m, "voxel_size"));
  TANDEM_RETURN_IF_ERROR(take(req.truncation(), &o.truncation_m, "truncation"));
  TANDEM_RETURN_IF_ERROR(take(req.max_weight(), &o.max_weight, "max_weight"));
  TANDEM_RETURN_IF_ERROR(take(req.max_depth(), &o.max_depth_m, "max_depth"));
  if (req.voxel_size() != 0 && req.truncation() == 0) o.truncation_m = 4 * o.voxel_size_m;
  if (req.max_blocks() != 0) o.max_blocks = int(std::min<uint32_t>(req.max_blocks(), INT32_MAX));
  if (limits.max_blocks > 0 && (o.max_blocks == 0 || o.max_blocks > limits.max_blocks)) o.max_blocks = limits.max_blocks;
  o.num_threads = defaults.map_threads;
  if (Status s = o.Validate(); !s.ok()) return InvalidArgument("map parameters: " + s.message());
  if (o.voxel_size_m < 1e-4f || o.voxel_size_m > 1.0f) return InvalidArgument("map.voxel_size must be in [1e-4, 1]");
  if (Status v = o.Validate(); !v.ok()) return InvalidArgument("map parameters: " + v.message());
  SessionPlacement placement;
  if (place) {
    TANDEM_ASSIGN_OR_RETURN(placement, place(o, camera));
  }
  auto map = MapBackend::Create(o, defaults.device, PlacedMapGpu(placement));
  if (!map.ok()) return Status(map.status().code(), "map: " + map.status().message());
  std::unique_ptr<Session> s(new Session(std::move(identity), camera, defaults, limits));
  s->placement_ = std::move(placement);
  TANDEM_RETURN_IF_ERROR(s->InitDepthSource());
  s->map_ = std::move(*map);
  s->ResolveDevice();
  s->max_depth_ = o.max_depth_m;
  s->codec_ = mesh::CodecOptionsForVoxel(o.voxel_size_m, defaults.mesh_steps_per_voxel);
  s->send_filter_ = BlockSendFilter(defaults.mesh_min_change_voxels * o.voxel_size_m);
  int fused_height = 0;
  const int fused_width = s->FusedDepthWidth(&fused_height);
  s->raycast_downsample_ = ResolveRaycastDownsample(defaults.raycast_downsample, s->camera_, fused_width, fused_height);
  return s;
}

v1::MapParameters Session::map_parameters() const {
  v1::MapParameters p;
  const tsdf::TsdfOptions& o = map_options_;
  p.set_voxel_size(o.voxel_size_m);
  p.set_truncation(o.truncation_m);
  p.set_max_weight(o.max_weight);
  p.set_max_depth(o.max_depth_m);
  p.set_max_blocks(uint32_t(o.max_blocks));
  return p;
}

void Session::ReplaceTokens(std::string token, std::string viewer_token) {
  std::lock_guard<std::mutex> lock(identity_mutex_);
  identity_.token = std::move(token);
  identity_.viewer_token = std::move(viewer_token);
}

void Session::Touch() { last_activity_.store(NowUnixSeconds()); }

void Session::FillInfo(v1::SessionInfo* info) const {
  info->set_session_id(identity_.id);
  info->set_client_name(identity_.client_name);
  info->set_state(track_streams.load() > 0 ? v1::SessionInfo::STATE_ACTIVE : v1::SessionInfo::STATE_IDLE);
  CameraToProto(camera_, info->mutable_camera());
  *info->mutable_map() = map_parameters();
  info->set_keyframes(num_keyframes_.load());
  info->set_keyframes_fused(num_fused_.load());
  info->set_blocks(num_map_blocks_.load());
  info->set_mesh_generation(mesh_cache_.generation());
  info->set_created_unix_s(identity_.created_unix_s);
  info->set_last_activity_unix_s(last_activity_.load());
  info->set_mesh_lattice_step(codec_.step);
  info->set_device(device_);
}

grpc::Status Session::DecodeRecord(KeyframeRecord* r) const {
  if (!r->image) {
    bool gray = false;
    auto img = DecodeImage(r->image_bytes, r->codec == v1::EncodedImage::CODEC_JPEG ? ImageCodec::kJpeg : ImageCodec::kPng,
                           &gray);
    if (!img.ok()) return Error(grpc::StatusCode::INVALID_ARGUMENT, KfName(r->id) + ": " + img.status().message());
    if (img->width() != camera_.width || img->height() != camera_.height) {
      return Error(grpc::StatusCode::INVALID_ARGUMENT,
                   KfName(r->id) + ": image is " + std::to_string(img->width()) + "x" + std::to_string(img->height()) +
                       ", the session's camera is " + std::to_string(camera_.width) + "x" +
                       std::to_string(camera_.height));
    }
    r->image = std::make_shared<const ImageRgb>(std::move(*img));
  }
  if (!r->depth_png.empty() && !r->sensor_depth) {
    auto raw = DecodePng16(r->depth_png);
    if (!raw.ok()) return Error(grpc::StatusCode::INVALID_ARGUMENT, KfName(r->id) + ": sensor " + raw.status().message());
    if (raw->width() != camera_.width || raw->height() != camera_.height) {
      return Error(grpc::StatusCode::INVALID_ARGUMENT,
                   KfName(r->id) + ": sensor depth is " + std::to_string(raw->width()) + "x" +
                       std::to_string(raw->height()) + ", the session's camera is " + std::to_string(camera_.width) +
                       "x" + std::to_string(camera_.height));
    }
    r->sensor_depth = std::make_shared<const DepthMap>(U16ToDepth(*raw, r->depth_scale));
  }
  return grpc::Status::OK;
}

grpc::Status Session::AddKeyframe(const v1::Keyframe& kf, size_t message_bytes, double* retry_after_s) {
  Touch();
  if (retry_after_s) *retry_after_s = 0;
  const uint64_t id = kf.id();
  if (keyframes_.count(id)) {
    return Error(grpc::StatusCode::ALREADY_EXISTS, KfName(id) + " is already stored (acknowledged; need not be resent)");
  }
  if (!keyframes_.empty() && id < keyframes_.rbegin()->first) {
    return Error(grpc::StatusCode::FAILED_PRECONDITION,
                 KfName(id) + " is out of order: ids must increase (newest stored is " +
                     std::to_string(keyframes_.rbegin()->first) + ")");
  }
  // Stored keyframes are never removed, so waiting cannot make room: final
  // (FAILED_PRECONDITION, mapping.proto's Track rules), not "try again".
  if (int(keyframes_.size()) >= limits_.max_keyframes) {
    return Error(grpc::StatusCode::FAILED_PRECONDITION,
                 KfName(id) + ": the session holds its limit of " + std::to_string(limits_.max_keyframes) +
                     " keyframes (session.max_keyframes) and stores no more; a new session takes further keyframes");
  }
  if (limits_.max_bytes_per_s > 0) {
    const double cap = limits_.max_bytes_per_s * limits_.burst_s;
    if (double(message_bytes) > cap) {
      // Even a full bucket never holds it: resending cannot help.
      return Error(grpc::StatusCode::INVALID_ARGUMENT,
                   KfName(id) + ": the keyframe is " + std::to_string(message_bytes) +
                       " bytes, more than the session's byte-rate limit ever lets through at once (" + FormatBytes(cap) +
                       " = session.max_bytes_per_s " + FormatBytes(limits_.max_bytes_per_s) + "/s x session.burst_s " +
                       FormatSeconds(limits_.burst_s) + "); send smaller keyframes");
    }
    const double now = SteadySeconds();
    bucket_bytes_ = std::min(cap, bucket_bytes_ + std::max(0.0, now - bucket_time_s_) * limits_.max_bytes_per_s);
    bucket_time_s_ = now;
    if (double(message_bytes) > bucket_bytes_) {
      // Rounded up to the millisecond, so that a resend after it finds the bytes.
      const double wait_s = std::ceil(1e3 * (double(message_bytes) - bucket_bytes_) / limits_.max_bytes_per_s) / 1e3;
      if (retry_after_s) *retry_after_s = wait_s;
      return Error(grpc::StatusCode::RESOURCE_EXHAUSTED,
                   KfName(id) + ": over the session's rate limit of " + FormatBytes(limits_.max_bytes_per_s) +
                       "/s (" + std::to_string(message_bytes) + " bytes); resend after " + FormatSeconds(wait_s));
    }
    bucket_bytes_ -= double(message_bytes);
  }
  const v1::EncodedImage& img = kf.image();
  if (img.codec() != v1::EncodedImage::CODEC_JPEG && img.codec() != v1::EncodedImage::CODEC_PNG) {
    return Error(grpc::StatusCode::INVALID_ARGUMENT, KfName(id) + ": image.codec must be JPEG or PNG");
  }
  if (img.width() != uint32_t(camera_.width) || img.height() != uint32_t(camera_.height)) {
    return Error(grpc::StatusCode::INVALID_ARGUMENT,
                 KfName(id) + ": image is declared " + std::to_string(img.width()) + "x" + std::to_string(img.height()) +
                     ", the session's camera is " + std::to_string(camera_.width) + "x" + std::to_string(camera_.height));
  }
  KeyframeRecord r;
  r.id = id;
  r.timestamp = kf.timestamp();
  if (!std::isfinite(r.timestamp)) return Error(grpc::StatusCode::INVALID_ARGUMENT, KfName(id) + ": timestamp is not finite");
  if (Status s = PoseFromProto(kf.pose(), KfName(id), &r.T_world_cam); !s.ok()) {
    return Error(grpc::StatusCode::INVALID_ARGUMENT, s.message());
  }
  r.affine_a = kf.brightness().a();
  r.affine_b = kf.brightness().b();
  if (!std::isfinite(r.affine_a) || !std::isfinite(r.affine_b)) {
    return Error(grpc::StatusCode::INVALID_ARGUMENT, KfName(id) + ": brightness is not finite");
  }
  r.mean_sparse_depth = kf.mean_sparse_depth();
  if (!std::isfinite(r.mean_sparse_depth) || r.mean_sparse_depth < 0) {
    return Error(grpc::StatusCode::INVALID_ARGUMENT, KfName(id) + ": mean_sparse_depth must be finite and >= 0");
  }
  r.codec = img.codec();
  r.image_bytes = img.data();
  if (kf.has_sensor_depth()) {
    const v1::DepthImage& d = kf.sensor_depth();
    if (!std::isfinite(d.scale()) || d.scale() <= 0) {
      return Error(grpc::StatusCode::INVALID_ARGUMENT, KfName(id) + ": sensor_depth.scale must be > 0");
    }
    if (d.width() != uint32_t(camera_.width) || d.height() != uint32_t(camera_.height)) {
      return Error(grpc::StatusCode::INVALID_ARGUMENT, KfName(id) + ": sensor_depth is declared " +
                                                           std::to_string(d.width()) + "x" + std::to_string(d.height()) +
                                                           ", the session's camera is " + std::to_string(camera_.width) +
                                                           "x" + std::to_string(camera_.height));
    }
    r.depth_png = d.png16();
    r.depth_scale = d.scale();
  }
  grpc::Status decoded = DecodeRecord(&r);
  if (!decoded.ok()) return decoded;
  // Per-keyframe work of the depth source (MVS features), once, on arrival.
  const auto t0 = Clock::now();
  Status prepared = depth_source_->OnKeyframe({r.id, r.T_world_cam, r.affine_a, r.affine_b, r.image, r.sensor_depth,
                                               r.mean_sparse_depth});
  const double features_ms = MsSince(t0);
  if (!prepared.ok()) {
    // Not fatal: the source retries when a window needs the keyframe.
    std::fprintf(stderr, "tandem_server: session %s: %s: %s\n", identity_.id.c_str(), depth_source_->name(),
                 prepared.message().c_str());
  }
  keyframes_.emplace(id, std::move(r));
  num_keyframes_.store(keyframes_.size());
  {
    std::lock_guard<std::mutex> lock(totals_mutex_);
    ++totals_.keyframes;
    totals_.features_ms += features_ms;
  }
  return grpc::Status::OK;
}

grpc::Status Session::ApplyWindow(const v1::WindowUpdate& w, KeyframeWindow* out, uint64_t* first_bad_id) {
  Touch();
  *first_bad_id = w.members_size() > 0 ? w.members(0).keyframe_id() : 0;
  if (w.members_size() == 0) return Error(grpc::StatusCode::INVALID_ARGUMENT, "window update has no members");
  if (w.members_size() > limits_.max_window) {
    return Error(grpc::StatusCode::INVALID_ARGUMENT, "window update has " + std::to_string(w.members_size()) +
                                                         " members; at most " + std::to_string(limits_.max_window));
  }
  std::vector<SE3> poses(size_t(w.members_size()));
  for (int i = 0; i < w.members_size(); ++i) {
    const auto& m = w.members(i);
    *first_bad_id = m.keyframe_id();
    if (i > 0 && m.keyframe_id() <= w.members(i - 1).keyframe_id()) {
      return Error(grpc::StatusCode::INVALID_ARGUMENT, "window member " + KfName(m.keyframe_id()) + " after " +
                                                           KfName(w.members(i - 1).keyframe_id()) +
                                                           ": members must be ordered oldest first (ids increasing)");
    }
    if (!keyframes_.count(m.keyframe_id())) {
      return Error(grpc::StatusCode::NOT_FOUND, "window member " + KfName(m.keyframe_id()) + " was never stored");
    }
    if (Status s = PoseFromProto(m.pose(), "window member " + KfName(m.keyframe_id()), &poses[size_t(i)]); !s.ok()) {
      return Error(grpc::StatusCode::INVALID_ARGUMENT, s.message());
    }
    if (!std::isfinite(m.brightness().a()) || !std::isfinite(m.brightness().b())) {
      return Error(grpc::StatusCode::INVALID_ARGUMENT, "window member " + KfName(m.keyframe_id()) + ": brightness is not finite");
    }
  }
  out->camera = camera_;
  out->keyframes.clear();
  for (int i = 0; i < w.members_size(); ++i) {
    KeyframeRecord& r = keyframes_.at(w.members(i).keyframe_id());
    r.T_world_cam = poses[size_t(i)];
    if (w.members(i).has_brightness()) {
      r.affine_a = w.members(i).brightness().a();
      r.affine_b = w.members(i).brightness().b();
    }
    *first_bad_id = r.id;
    grpc::Status s = DecodeRecord(&r);  // after a load, images are decoded on demand
    if (!s.ok()) return s;
    out->keyframes.push_back({r.id, r.T_world_cam, r.affine_a, r.affine_b, r.image, r.sensor_depth, r.mean_sparse_depth});
  }
  return grpc::Status::OK;
}

grpc::Status Session::ApplyMarginalized(const v1::Marginalized& m, uint64_t* first_bad_id) {
  Touch();
  for (uint64_t id : m.keyframe_ids()) {
    *first_bad_id = id;
    if (!keyframes_.count(id)) return Error(grpc::StatusCode::NOT_FOUND, "marginalised " + KfName(id) + " was never stored");
  }
  for (uint64_t id : m.keyframe_ids()) {
    KeyframeRecord& r = keyframes_.at(id);
    r.marginalized = true;
    r.image.reset();  // final pose; the compressed bytes stay for saving
    r.sensor_depth.reset();
    depth_source_->Forget(id);
  }
  return grpc::Status::OK;
}

bool Session::MeshIntervalPassed() const {
  return SteadySeconds() - last_mesh_publish_s_.load() >= defaults_.mesh_interval_s;
}

void Session::PublishMeshIfDue(MapResult* timing) {
  if (MeshIntervalPassed()) {
    PublishMesh(timing);
  } else {
    mesh_pending_.store(true);
  }
}

void Session::FlushMesh() {
  mesh_flush_claimed_.store(false);
  if (mesh_pending_.load()) PublishMesh();
}

void Session::SyncMesh() { PublishMesh(nullptr, /*exact=*/true); }

void Session::Retire() {
  // The map and the depth source hold the session's device memory; the
  // lease is its share in the placer's book. The map's parameters, device
  // name and mesh cache stay for FillInfo and the viewers still attached.
  map_.reset();
  depth_source_.reset();
  recheck_.reset();
  depth_filter_ = DepthConsistencyFilter(depth_filter_.options());
  placement_.lease.reset();
}

bool Session::ClaimMeshFlush() {
  if (!mesh_pending_.load() || !MeshIntervalPassed()) return false;
  return !mesh_flush_claimed_.exchange(true);
}

void Session::PublishMesh(MapResult* timing, bool exact) {
  mesh_pending_.store(false);
  last_mesh_publish_s_.store(SteadySeconds());
  auto t0 = Clock::now();
  auto meshed = map_->UpdateMesh();
  if (!meshed.ok()) {
    std::fprintf(stderr, "tandem_server: session %s: meshing: %s\n", identity_.id.c_str(), meshed.status().message().c_str());
  }
  // An exact pass looks again at every block changed since the last one
  // (the ones held back by the tolerance since then among them).
  // mesh_min_change_voxels 0: every changed block goes, nothing is held
  // back and no copies are kept.
  const bool filtered = defaults_.mesh_min_change_voxels > 0;
  if (!filtered) exact = false;
  tsdf::MeshDelta changed = map_->MeshChangesSince(exact ? exact_generation_ : published_generation_);
  if (exact && exact_generation_ == 0 && published_generation_ > 0) {
    // Changes since 0 are the whole mesh without empty blocks: the blocks
    // that lost their surface since the last publication come from here.
    for (tsdf::BlockMesh& b : map_->MeshChangesSince(published_generation_).blocks) {
      if (b.mesh.triangles.empty()) changed.blocks.push_back(std::move(b));
    }
  }
  std::vector<char> send(changed.blocks.size(), 0);
  ParallelFor(
      changed.blocks.size(), defaults_.encode_threads,
      [&](size_t begin, size_t end) {
        for (size_t i = begin; i < end; ++i) {
          send[i] = !filtered || send_filter_.ShouldSend(changed.blocks[i], exact) ? 1 : 0;
        }
      },
      /*min_chunk=*/256);
  tsdf::MeshDelta delta;
  delta.generation = changed.generation;
  for (size_t i = 0; i < changed.blocks.size(); ++i) {
    if (send[i]) delta.blocks.push_back(std::move(changed.blocks[i]));
  }
  if (exact) exact_generation_ = changed.generation;
  const double meshing_ms = MsSince(t0);
  t0 = Clock::now();
  // Blocks are coded independently, on encode_threads threads (a window on
  // the GPU changes some 10^4 blocks: coded one after the other this was
  // 1.4 s per window on an H100 server, more than its MVS, fusion, ray-cast
  // and meshing together).
  // Viewers page the cache by version: every block sent now carries one
  // version newer than all sent before, so a block the filter held back
  // (its map version older than what a viewer has seen) still reaches them.
  const uint64_t version =
      delta.blocks.empty() ? publish_version_ : std::max(delta.generation, publish_version_ + 1);
  std::vector<EncodedBlock> blocks(delta.blocks.size());
  std::vector<char> coded(delta.blocks.size(), 1);
  ParallelFor(
      delta.blocks.size(), defaults_.encode_threads,
      [&](size_t begin, size_t end) {
        for (size_t i = begin; i < end; ++i) {
          const tsdf::BlockMesh& b = delta.blocks[i];
          auto bytes = mesh::EncodeMesh(b.mesh, codec_);
          // A block that cannot be coded (it never happens for marching-cubes
          // output) is sent as deleted rather than stalling the stream.
          coded[i] = bytes.ok() ? 1 : 0;
          blocks[i] = {b.index, version, std::make_shared<const std::string>(bytes.ok() ? std::move(*bytes) : "")};
        }
      },
      /*min_chunk=*/64);
  uint64_t bytes_total = 0, triangles = 0;
  for (size_t i = 0; i < blocks.size(); ++i) {
    bytes_total += blocks[i].draco->size();
    if (!blocks[i].draco->empty()) triangles += delta.blocks[i].mesh.triangles.size();  // coded
  }
  const double draco_ms = MsSince(t0);
  if (timing != nullptr) {
    timing->meshing_ms = meshing_ms;
    timing->draco_ms = draco_ms;
    std::lock_guard<std::mutex> lock(totals_mutex_);
    totals_.meshing_ms += meshing_ms;
    totals_.draco_ms += draco_ms;
    totals_.draco_blocks += blocks.size();
    totals_.draco_bytes += bytes_total;
    totals_.draco_triangles += triangles;
  }
  for (size_t i = 0; filtered && i < delta.blocks.size(); ++i) {
    // What viewers hold: a block that failed to code was sent as deleted.
    send_filter_.Sent(coded[i] ? delta.blocks[i] : tsdf::BlockMesh{delta.blocks[i].index, version, {}});
  }
  published_generation_ = delta.generation;
  publish_version_ = version;
  num_map_blocks_.store(map_->num_blocks());
  mesh_cache_.Publish(version, std::move(blocks));
}

void Session::FuseRecheck(MapResult* result) {
  Recheck r = std::move(*recheck_);
  recheck_.reset();
  auto rec = keyframes_.find(r.keyframe_id);
  if (rec == keyframes_.end()) return;
  const SE3 T_world_cam = rec->second.T_world_cam;  // its latest pose
  auto latest_pose = [this](uint64_t id) -> std::optional<SE3> {
    auto k = keyframes_.find(id);
    if (k == keyframes_.end()) return std::nullopt;
    return k->second.T_world_cam;
  };
  const DepthFilterStats kept = depth_filter_.Apply(r.keyframe_id, &r.depth, r.camera, T_world_cam, latest_pose);
  if (kept.kept_pixels == 0) return;
  const ImageRgb* color = r.color.get();
  if (color != nullptr && (color->width() != r.depth.width() || color->height() != r.depth.height())) color = nullptr;
  const auto t0 = Clock::now();
  auto stats = map_->Integrate(r.depth, color, r.camera, T_world_cam);
  const double ms = MsSince(t0);
  result->fusion_ms += ms;
  {
    std::lock_guard<std::mutex> lock(totals_mutex_);
    totals_.fusion_ms += ms;
    if (stats.ok()) totals_.depth_pixels_fused += kept.kept_pixels;
  }
  if (!stats.ok()) return;  // the reference keeps the status it has
  if (defaults_.depth_observer) defaults_.depth_observer(identity_.id, r.keyframe_id, r.depth, r.camera, T_world_cam);
  if (!rec->second.fused) {  // an unconfirmed first reference: now fused
    rec->second.fused = true;
    num_fused_.fetch_add(1);
    v1::KeyframeStatus st;
    st.set_keyframe_id(r.keyframe_id);
    st.set_code(v1::KeyframeStatus::CODE_FUSED);
    st.set_message("fused where the next reference's MVS depth confirmed it");
    result->earlier_statuses.push_back(std::move(st));
  }
}

MapResult Session::RunMapJob(const KeyframeWindow& window) {
  const auto job_start = Clock::now();
  MapResult result;
  const WindowKeyframe& ref = window.reference();
  result.status.set_keyframe_id(ref.id);
  auto it = keyframes_.find(ref.id);
  if (it == keyframes_.end()) {
    result.status.set_code(v1::KeyframeStatus::CODE_ERROR);
    result.status.set_error_code(int(grpc::StatusCode::NOT_FOUND));
    result.status.set_message(KfName(ref.id) + " is no longer stored");
    return result;
  }
  if (it->second.fused) {
    // Depth is fused once per keyframe (the TSDF cannot take it back out).
    result.status.set_code(v1::KeyframeStatus::CODE_FUSED);
    result.status.set_message("already fused");
  } else if (window.keyframes.size() < depth_source_->min_window_size()) {
    result.status.set_code(v1::KeyframeStatus::CODE_SKIPPED);
    result.status.set_message(std::string(depth_source_->name()) + " needs windows of " +
                              std::to_string(depth_source_->min_window_size()) +
                              " keyframes; fused with a later window");
  } else {
    auto t0 = Clock::now();
    auto depth = depth_source_->Estimate(window);
    result.depth_ms = MsSince(t0);
    {
      std::lock_guard<std::mutex> lock(totals_mutex_);
      ++totals_.depth_estimates;
      totals_.depth_ms += result.depth_ms;
    }
    if (!depth.ok()) {
      result.status.set_code(v1::KeyframeStatus::CODE_ERROR);
      result.status.set_error_code(int(ToGrpcCode(depth.status().code())));
      result.status.set_message(std::string(depth_source_->name()) + " depth: " + depth.status().message());
    } else {
      DepthMap& d = depth->depth;
      uint64_t predicted_pixels = 0;
      for (float v : d.pixels()) predicted_pixels += IsValidDepth(v) ? 1 : 0;
      if (!depth->confidence.empty() && depth->confidence.size() == d.size()) {
        for (size_t p = 0; p < d.size(); ++p) {
          if (depth->confidence.data()[p] < defaults_.min_confidence) d.data()[p] = 0.0f;
        }
      }
      const PinholeCamera& depth_camera = depth->camera ? *depth->camera : window.camera;
      DepthFilterStats filtered;
      if (depth_filter_.enabled()) {
        DepthMap predicted = d;  // unfiltered: it confirms (or not) later references
        auto latest_pose = [this](uint64_t id) -> std::optional<SE3> {
          auto k = keyframes_.find(id);
          if (k == keyframes_.end()) return std::nullopt;
          return k->second.T_world_cam;  // the newest window pose (or the final one, once marginalised)
        };
        filtered = depth_filter_.Apply(ref.id, &d, depth_camera, ref.T_world_cam, latest_pose);
        depth_filter_.Remember(ref.id, predicted, depth_camera, ref.T_world_cam);
        // The previous reference's pixels no earlier prediction confirmed get
        // their second check, against this prediction; this reference's
        // unconfirmed pixels wait for the next one.
        if (recheck_ && recheck_->keyframe_id != ref.id) FuseRecheck(&result);
        DepthMap unconfirmed = std::move(predicted);
        for (size_t p = 0; p < d.size(); ++p) {
          if (IsValidDepth(d.data()[p])) unconfirmed.data()[p] = 0.0f;
        }
        recheck_ = Recheck{ref.id, std::move(unconfirmed), depth_camera, depth->camera ? depth->color : nullptr};
      } else {
        filtered = depth_filter_.Apply(ref.id, &d, depth_camera, ref.T_world_cam);  // counts only
      }
      {
        std::lock_guard<std::mutex> lock(totals_mutex_);
        totals_.depth_pixels_predicted += predicted_pixels;
      }
      const ImageRgb* color = depth->camera ? depth->color.get() : ref.image.get();
      if (color != nullptr && (color->width() != d.width() || color->height() != d.height())) color = nullptr;
      if (depth_filter_.enabled() && int(filtered.views_checked) < defaults_.consistency.min_consistent_views) {
        // The first reference(s) of a session: nothing could confirm them.
        {
          std::lock_guard<std::mutex> lock(totals_mutex_);
          ++totals_.unconfirmed_references;
        }
        result.status.set_code(v1::KeyframeStatus::CODE_SKIPPED);
        result.status.set_message("no earlier MVS depth to check its depth against (map.consistency_min_views = " +
                                  std::to_string(defaults_.consistency.min_consistent_views) +
                                  "); its depth is checked again against the next reference's");
      } else {
        t0 = Clock::now();
        auto stats = map_->Integrate(d, color, depth_camera, ref.T_world_cam);
        result.fusion_ms = MsSince(t0);
        {
          std::lock_guard<std::mutex> lock(totals_mutex_);
          ++totals_.fusions;
          totals_.fusion_ms += result.fusion_ms;
          if (stats.ok()) totals_.depth_pixels_fused += filtered.kept_pixels;
        }
        if (stats.ok() && defaults_.depth_observer) {
          defaults_.depth_observer(identity_.id, ref.id, d, depth_camera, ref.T_world_cam);
        }
        if (!stats.ok()) {
          result.status.set_code(v1::KeyframeStatus::CODE_ERROR);
          result.status.set_error_code(int(ToGrpcCode(stats.status().code())));
          result.status.set_message("fusion: " + stats.status().message());
        } else {
          it->second.fused = true;
          num_fused_.fetch_add(1);
          result.status.set_code(v1::KeyframeStatus::CODE_FUSED);
          if (stats->blocks_refused > 0) {
            result.status.set_message(std::to_string(stats->blocks_refused) +
                                      " blocks refused: the session's block budget is full");
          }
        }
      }
    }
  }
  const uint64_t before = published_generation_;
  PublishMeshIfDue(&result);
  result.blocks_changed = published_generation_ != before ? 1 : 0;

  // Depth for the client's tracker at its newest keyframe.
  const WindowKeyframe& newest = window.newest();
  tsdf::RaycastOptions ro;
  ro.max_depth_m = max_depth_;
  ro.compute_color = false;
  const auto cast_start = Clock::now();
  const int down = raycast_downsample_;
  const PinholeCamera cast_camera =
      down > 1 ? window.camera.Resized(std::max(1, window.camera.width / down), std::max(1, window.camera.height / down))
               : window.camera;
  auto cast = map_->Raycast(cast_camera, newest.T_world_cam, ro);
  if (cast.ok()) {
    const double scale = RenderScale(max_depth_);
    if (down > 1) cast->depth = UpsampleDepth(cast->depth, window.camera.width, window.camera.height);
    const auto png_start = Clock::now();
    auto png = EncodePng16(DepthToU16(cast->depth, scale));
    result.depth_png_ms = MsSince(png_start);
    if (png.ok()) {
      result.has_depth = true;
      result.rendered.set_keyframe_id(newest.id);
      PoseToProto(newest.T_world_cam, result.rendered.mutable_pose());
      v1::DepthImage* di = result.rendered.mutable_depth();
      di->set_png16(std::move(*png));
      di->set_scale(scale);
      di->set_width(uint32_t(window.camera.width));
      di->set_height(uint32_t(window.camera.height));
    }
  }
  result.raycast_ms = MsSince(cast_start);
  {
    std::lock_guard<std::mutex> lock(totals_mutex_);
    ++totals_.raycasts;
    totals_.raycast_ms += result.raycast_ms;
    totals_.depth_png_ms += result.depth_png_ms;
    ++totals_.map_jobs;
    totals_.map_job_ms += MsSince(job_start);
  }
  return result;
}

std::vector<v1::KeyframeStatus> Session::FinalStatuses() const {
  std::vector<v1::KeyframeStatus> out;
  for (const auto& [id, r] : keyframes_) {
    if (r.fused) {
      v1::KeyframeStatus st;
      st.set_keyframe_id(id);
      st.set_code(v1::KeyframeStatus::CODE_FUSED);
      out.push_back(std::move(st));
    } else if (auto it = map_states_.find(id); it != map_states_.end()) {
      out.push_back(it->second);
    }
  }
  return out;
}

void Session::RecordMapStatus(const v1::KeyframeStatus& status) {
  auto it = keyframes_.find(status.keyframe_id());
  if (it == keyframes_.end()) return;
  if (status.code() == v1::KeyframeStatus::CODE_SKIPPED || status.code() == v1::KeyframeStatus::CODE_ERROR) {
    if (!it->second.fused) map_states_[status.keyframe_id()] = status;
  } else if (status.code() == v1::KeyframeStatus::CODE_FUSED) {
    map_states_.erase(status.keyframe_id());
  }
}

std::vector<v1::KeyframeStatus> Session::SkipUnfinished(uint64_t below_id, const std::string& reason) {
  std::vector<v1::KeyframeStatus> out;
  for (auto it = keyframes_.begin(); it != keyframes_.end() && it->first < below_id; ++it) {
    if (it->second.fused || map_states_.count(it->first)) continue;
    v1::KeyframeStatus st;
    st.set_keyframe_id(it->first);
    st.set_code(v1::KeyframeStatus::CODE_SKIPPED);
    st.set_message(reason);
    map_states_[it->first] = st;
    out.push_back(std::move(st));
  }
  return out;
}

std::vector<uint64_t> Session::KeyframeIds() const {
  std::vector<uint64_t> ids;
  ids.reserve(keyframes_.size());
  for (const auto& [id, r] : keyframes_) ids.push_back(id);
  return ids;
}

TriangleMesh Session::ExtractMesh() {
  (void)map_->UpdateMesh();
  return map_->ExtractMesh();
}

// ---------------------------------------------------------------- files ----
//
// <dir>/session.txt   "key value" lines (format version, identity, camera, map)
// <dir>/keyframes.txt one line per keyframe: id timestamp tx ty tz qx qy qz qw
//                     a b codec marginalized fused depth_scale [mean_sparse_depth]
// <dir>/kf/<id>.img   the image bytes as the client sent them (JPEG or PNG)
// <dir>/kf/<id>.depth the sensor depth PNG as sent (when there was one)
// <dir>/map.tsdf      TsdfMap::Save
// The directory is written as <dir>.saving and renamed over <dir>.

StatusOr<uint64_t> Session::Save(const std::string& dir) {
  const std::string tmp = dir + ".saving";
  std::error_code ec;
  TANDEM_RETURN_IF_ERROR(RemoveTree(tmp));  // a save that died half way
  fs::create_directories(fs::path(tmp) / "kf", ec);
  if (ec) return Internal("cannot create " + tmp + ": " + ec.message());
  uint64_t bytes = 0;
  std::string token, viewer_token;
  {
    std::lock_guard<std::mutex> lock(identity_mutex_);
    token = identity_.token;
    viewer_token = identity_.viewer_token;
  }
  std::ostringstream meta;
  meta << std::setprecision(17);
  const tsdf::TsdfOptions& o = map_->options();
  meta << "format " << kFileFormatVersion << "\n"
       << "session_id " << identity_.id << "\n"
       << "client_name " << Sanitize(identity_.client_name) << "\n"
       << "token " << token << "\n"
       << "viewer_token " << viewer_token << "\n"
       << "created_unix_s " << identity_.created_unix_s << "\n"
       << "camera " << camera_.fx << " " << camera_.fy << " " << camera_.cx << " " << camera_.cy << " " << camera_.width
       << " " << camera_.height << "\n"
       << "map " << o.voxel_size_m << " " << o.truncation_m << " " << o.max_weight << " " << o.min_depth_m << " "
       << o.max_depth_m << " " << o.max_blocks << "\n";
  std::ostringstream kfs;
  kfs << std::setprecision(17);
  for (const auto& [id, r] : keyframes_) {
    const auto& q = r.T_world_cam.quaternion();
    const auto& t = r.T_world_cam.translation();
    kfs << id << " " << r.timestamp << " " << t.x() << " " << t.y() << " " << t.z() << " " << q.x() << " " << q.y()
        << " " << q.z() << " " << q.w() << " " << r.affine_a << " " << r.affine_b << " " << int(r.codec) << " "
        << int(r.marginalized) << " " << int(r.fused) << " " << r.depth_scale << " " << r.mean_sparse_depth << "\n";
    TANDEM_RETURN_IF_ERROR(WriteFile(tmp + "/kf/" + std::to_string(id) + ".img", r.image_bytes));
    bytes += r.image_bytes.size();
    if (!r.depth_png.empty()) {
      TANDEM_RETURN_IF_ERROR(WriteFile(tmp + "/kf/" + std::to_string(id) + ".depth", r.depth_png));
      bytes += r.depth_png.size();
    }
  }
  TANDEM_RETURN_IF_ERROR(WriteFile(tmp + "/session.txt", meta.str()));
  TANDEM_RETURN_IF_ERROR(WriteFile(tmp + "/keyframes.txt", kfs.str()));
  TANDEM_RETURN_IF_ERROR(WriteFile(tmp + "/map_states.txt", MapStatesText(map_states_)));
  TANDEM_RETURN_IF_ERROR(map_->Save(tmp + "/map.tsdf"));
  fs::permissions(tmp + "/session.txt", fs::perms::owner_read | fs::perms::owner_write, ec);  // holds the tokens
  bytes += meta.str().size() + kfs.str().size() + fs::file_size(tmp + "/map.tsdf", ec);
  const std::string old = dir + ".old";
  (void)RemoveTree(old);  // if it stays, the rename below says so
  ec.clear();               // what permissions / file_size above left is not the rename's
  if (fs::exists(dir)) fs::rename(dir, old, ec);
  if (ec) return Internal("cannot replace " + dir + ": " + ec.message());
  fs::rename(tmp, dir, ec);
  if (ec) return Internal("cannot rename " + tmp + " to " + dir + ": " + ec.message());
  (void)RemoveTree(old);  // the new save is in place; a leftover is removed next time
  return bytes;
}

StatusOr<std::unique_ptr<Session>> Session::Load(const std::string& dir, const MapDefaults& defaults,
                                                 const SessionLimits& limits, const SessionPlacer& place) {
  TANDEM_ASSIGN_OR_RETURN(std::string meta, ReadFile(dir + "/session.txt"));
  std::istringstream in(meta);
  std::string line;
  Identity identity;
  PinholeCamera K;
  tsdf::TsdfOptions o = defaults.tsdf;
  int format = 0;
  bool have_camera = false, have_map = false;
  while (std::getline(in, line)) {
    std::istringstream ls(line);
    std::string key;
    ls >> key;
    if (key == "format") ls >> format;
    else if (key == "session_id") ls >> identity.id;
    else if (key == "client_name") {
      std::getline(ls, identity.client_name);
      if (!identity.client_name.empty() && identity.client_name[0] == ' ') identity.client_name.erase(0, 1);
    } else if (key == "token") ls >> identity.token;
    else if (key == "viewer_token") ls >> identity.viewer_token;
    else if (key == "created_unix_s") ls >> identity.created_unix_s;
    else if (key == "camera") have_camera = bool(ls >> K.fx >> K.fy >> K.cx >> K.cy >> K.width >> K.height);
    else if (key == "map") {
      have_map = bool(ls >> o.voxel_size_m >> o.truncation_m >> o.max_weight >> o.min_depth_m >> o.max_depth_m >> o.max_blocks);
    }
  }
  if (format != kFileFormatVersion) {
    return DataLoss(dir + "/session.txt: unsupported format " + std::to_string(format));
  }
  if (identity.id.empty() || identity.token.empty() || !have_camera || !have_map) {
    return DataLoss(dir + "/session.txt: missing session_id, token, camera or map");
  }
  if (Status s = K.Validate(); !s.ok()) return DataLoss(dir + "/session.txt: camera: " + s.message());
  // The server's current session.max_blocks caps the saved block budget, as
  // it caps a new session's (Create). A saved map that already holds more
  // blocks than the cap is refused rather than cut down: its budget policy
  // would evict (or a GPU map reserved at the cap could not hold) saved
  // blocks, so the operator raises session.max_blocks to load it.
  const std::string map_path = dir + "/map.tsdf";
  TANDEM_ASSIGN_OR_RETURN(tsdf::MapFileInfo saved_map, tsdf::TsdfMap::ReadFileInfo(map_path));
  const int saved_budget = saved_map.options.max_blocks;
  int budget = saved_budget;
  if (limits.max_blocks > 0 && (budget == 0 || budget > limits.max_blocks)) budget = limits.max_blocks;
  if (budget != saved_budget && saved_map.num_blocks > uint64_t(budget)) {
    // The header's count is not covered by a check of its own: a file
    // that does not load (checksum, truncation) is refused for that.
    TANDEM_RETURN_IF_ERROR(tsdf::TsdfMap::Load(map_path).status());
    return FailedPrecondition("session " + identity.id + ": its saved map holds " +
                              std::to_string(saved_map.num_blocks) + " TSDF blocks, more than this server's limit of " +
                              std::to_string(limits.max_blocks) + " (session.max_blocks; saved with a budget of " +
                              (saved_budget > 0 ? std::to_string(saved_budget) : std::string("none")) +
                              "); raise session.max_blocks to at least " + std::to_string(saved_map.num_blocks) +
                              " to load it");
  }
  o.max_blocks = budget;
  // Placed by that budget (the rest of the map's options are the file's,
  // read with its voxels).
  SessionPlacement placement;
  if (place) {
    TANDEM_ASSIGN_OR_RETURN(placement, place(o, K));
  }
  TANDEM_ASSIGN_OR_RETURN(std::unique_ptr<MapBackend> map,
                          MapBackend::Load(map_path, defaults.device, PlacedMapGpu(placement),
                                           budget != saved_budget ? budget : 0, defaults.map_threads));
  std::unique_ptr<Session> s(new Session(identity, K, defaults, limits));
  s->placement_ = std::move(placement);
  TANDEM_RETURN_IF_ERROR(s->InitDepthSource());
  s->map_ = std::move(map);
  s->ResolveDevice();
  s->max_depth_ = s->map_->options().max_depth_m;
  s->codec_ = mesh::CodecOptionsForVoxel(s->map_->options().voxel_size_m, defaults.mesh_steps_per_voxel);
  s->send_filter_ = BlockSendFilter(defaults.mesh_min_change_voxels * s->map_->options().voxel_size_m);
  int fused_height = 0;
  const int fused_width = s->FusedDepthWidth(&fused_height);
  s->raycast_downsample_ = ResolveRaycastDownsample(defaults.raycast_downsample, s->camera_, fused_width, fused_height);

  TANDEM_ASSIGN_OR_RETURN(std::string kfs, ReadFile(dir + "/keyframes.txt"));
  std::istringstream kin(kfs);
  int line_no = 0;
  while (std::getline(kin, line)) {
    ++line_no;
    if (line.empty()) continue;
    std::istringstream ls(line);
    KeyframeRecord r;
    double t[3], q[4];
    int codec = 0, marg = 0, fused = 0;
    if (!(ls >> r.id >> r.timestamp >> t[0] >> t[1] >> t[2] >> q[0] >> q[1] >> q[2] >> q[3] >> r.affine_a >> r.affine_b >>
          codec >> marg >> fused >> r.depth_scale)) {
      return DataLoss(dir + "/keyframes.txt:" + std::to_string(line_no) + ": malformed line");
    }
    if (!(ls >> r.mean_sparse_depth) || !std::isfinite(r.mean_sparse_depth) || r.mean_sparse_depth < 0) {
      r.mean_sparse_depth = 0;  // files written before the column existed
    }
    r.T_world_cam = SE3(Eigen::Quaterniond(q[3], q[0], q[1], q[2]), Eigen::Vector3d(t[0], t[1], t[2]));
    r.codec = v1::EncodedImage::Codec(codec);
    r.marginalized = marg != 0;
    r.fused = fused != 0;
    TANDEM_ASSIGN_OR_RETURN(r.image_bytes, ReadFile(dir + "/kf/" + std::to_string(r.id) + ".img"));
    if (r.depth_scale > 0) {
      TANDEM_ASSIGN_OR_RETURN(r.depth_png, ReadFile(dir + "/kf/" + std::to_string(r.id) + ".depth"));
    }
    s->num_fused_.fetch_add(r.fused ? 1 : 0);
    s->keyframes_.emplace(r.id, std::move(r));
  }
  s->num_keyframes_.store(s->keyframes_.size());
  if (fs::exists(dir + "/map_states.txt")) {  // absent in saves older than the file
    TANDEM_ASSIGN_OR_RETURN(std::string states, ReadFile(dir + "/map_states.txt"));
    TANDEM_RETURN_IF_ERROR(ParseMapStates(states, dir + "/map_states.txt", &s->map_states_));
  }
  s->PublishMesh();
  return s;
}

}  // namespace tandem::service
