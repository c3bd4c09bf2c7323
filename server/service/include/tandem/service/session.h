// One mapping session: its keyframe store, TSDF map, mesh cache, limits and
// files. The gRPC layer (mapping_server.cpp) owns sessions and runs every
// method marked "lane" as a job of the session's scheduler lane, so those
// never run concurrently with each other; the other methods are thread-safe.
#pragma once

#include <atomic>
#include <cstdint>
#include <functional>
#include <map>
#include <memory>
#include <mutex>
#include <optional>
#include <string>
#include <vector>

#include <grpcpp/support/status.h>

#include "tandem/common/camera.h"
#include "tandem/common/geometry.h"
#include "tandem/mesh/mesh_codec.h"
#include "tandem/service/block_send_filter.h"
#include "tandem/service/depth_filter.h"
#include "tandem/service/depth_source.h"
#include "tandem/service/map_backend.h"
#include "tandem/service/mesh_cache.h"
#include "tandem/service/mvs_depth_source.h"
#include "tandem/service/placement.h"
#include "tandem/service/scheduler.h"
#include "tandem/tsdf/tsdf_map.h"
#include "tandem/v1/mapping.pb.h"

namespace tandem::service {

/// Limits of one session (0 = unlimited where noted).
struct SessionLimits {
  int max_keyframes = 10000;           ///< stored keyframes; further ones are refused for good
  /// TSDF blocks (6 KiB each); caps MapParameters.max_blocks at open, and
  /// the saved budget at load (Session::Load), 0 = unlimited.
  int max_blocks = 200000;
  double max_bytes_per_s = 64e6;       ///< received keyframe bytes per second (token bucket), 0 = unlimited
  /// Bucket size in seconds of max_bytes_per_s: also the largest keyframe
  /// message accepted (max_bytes_per_s x burst_s bytes).
  double burst_s = 2.0;
  int max_window = 32;                 ///< members of a WindowUpdate
  Status Validate() const;
};

/// Where each session's fused depth comes from (depth_source.h).
enum class DepthSourceKind {
  kSensor,     ///< the depth the client sends with each keyframe
  kCvaMvsNet,  ///< CVA-MVSNet on the keyframe window (needs LibTorch)
};
const char* DepthSourceKindName(DepthSourceKind kind);  ///< "sensor", "cva_mvsnet"
StatusOr<DepthSourceKind> ParseDepthSourceKind(const std::string& name);

/// Called after a window's depth was fused (on a scheduler worker; keep it
/// short): the depth as fused (confidence mask applied) in `camera` at the
/// reference keyframe's pose. For evaluation tools.
using DepthObserver = std::function<void(const std::string& session_id, uint64_t keyframe_id, const DepthMap& depth,
                                         const PinholeCamera& camera, const SE3& T_world_cam)>;

/// Server defaults for MapParameters fields left at 0, and the map work.
struct MapDefaults {
  tsdf::TsdfOptions tsdf;              ///< voxel, truncation, max weight, depth range, policy
  int map_threads = 1;                 ///< CPU threads per map job (scheduler workers run in parallel)
  int encode_threads = 0;              ///< threads Draco-coding a window's changed blocks (0 = all hardware threads)
  /// Seconds between mesh publications of a session (meshing + Draco of the
  /// blocks changed since the last one); windows in between only mark the
  /// mesh pending, and the server publishes it once the interval has passed
  /// (after the next window, or from its housekeeping when none comes).
  /// 0 = after every window.
  double mesh_interval_s = 1.0;
  /// A changed block goes to viewers only when a vertex moved by more than
  /// this many voxels (or its triangles or a colour changed) against the copy
  /// they have (BlockSendFilter); the end of a Track stream, DownloadMesh and
  /// save/close send every difference. 0 = every changed block.
  double mesh_min_change_voxels = 0.1;
  int mesh_steps_per_voxel = mesh::kDefaultStepsPerVoxel;
  float min_confidence = 0.5f;         ///< depth pixels below this confidence are not fused
  /// Multi-view consistency of predicted (cva_mvsnet) depth before fusion
  /// (depth_filter.h); sensor depth is fused as measured.
  DepthConsistencyOptions consistency;
  /// The depth sent back to the tracker is ray-cast at the camera size
  /// divided by this (1 = full size; 2: 320x240 for 640x480) and upsampled
  /// to the camera size (RenderedDepth is at the camera's size, in its
  /// intrinsics; bilinear on smooth surfaces, nearest at edges). 0 = auto:
  /// the ray-cast has about the resolution of the depth the map is fused
  /// from (camera size / fused depth size, rounded down): 4 for 640x480
  /// with CVA-MVSNet on the CPU at 160x128 (the ray-cast depth is then as
  /// accurate as at full size, demo abs-rel 0.063 both, at a sixteenth of
  /// the rays), 1 for MVS at the camera size (CUDA) and for sensor depth.
  int raycast_downsample = 0;
  MapDevice device = MapDevice::kAuto; ///< TSDF on CUDA when available (auto), or forced
  DepthSourceKind depth_source = DepthSourceKind::kSensor;
  MvsDepthOptions mvs;                 ///< for kCvaMvsNet
  /// The shared network for kCvaMvsNet; MappingServer::Start creates it from
  /// `mvs` when null (PrepareMapDefaults).
  std::shared_ptr<MvsEngine> mvs_engine;
  DepthObserver depth_observer;        ///< optional
  Status Validate() const;
};

/// Creates what `defaults` needs before sessions open (the MVS engine for
/// kCvaMvsNet) and returns a log line saying which depth source and map
/// device sessions get; the error says what is missing (no LibTorch, no
/// weight file, no CUDA for device cuda).
StatusOr<std::string> PrepareMapDefaults(MapDefaults* defaults);

/// Where the server placed a session (placement.h).
struct SessionPlacement {
  /// CUDA device of the session's map (when it is on CUDA) and MVS engine;
  /// kCpuDevice: the CPU (a CUDA map then goes to device 0).
  int gpu = kCpuDevice;
  std::shared_ptr<MvsEngine> mvs_engine;  ///< the engine of that device; null: MapDefaults::mvs_engine
  bool reserve_budget = false;            ///< MapGpuOptions::reserve_budget (a GPU memory limit)
  /// The placer's accounting of the session's GPU memory: held until the
  /// session is retired (Session::Retire, at close or expiry) or destroyed.
  std::shared_ptr<const void> lease;
};
/// Chooses a session's placement once its map options (block budget) and
/// camera are known; an error refuses the session with that status.
using SessionPlacer =
    std::function<StatusOr<SessionPlacement>(const tsdf::TsdfOptions& map, const PinholeCamera& camera)>;

/// Time spent per stage of a session, summed (milliseconds), and counts.
struct StageTotals {
  uint64_t keyframes = 0;       ///< stored
  double features_ms = 0;       ///< depth source per keyframe (MVS features)
  uint64_t map_jobs = 0;        ///< windows whose map work ran
  uint64_t depth_estimates = 0; ///< windows whose depth source ran
  double depth_ms = 0;          ///< depth source per window (MVS cost volumes + regularisation)
  uint64_t fusions = 0;
  double fusion_ms = 0;
  double meshing_ms = 0;        ///< incremental marching cubes of changed blocks
  double draco_ms = 0;          ///< Draco encoding of changed blocks
  uint64_t raycasts = 0;
  double raycast_ms = 0;        ///< ray-cast at the newest keyframe (+ upsampling) + 16-bit PNG encoding
  double depth_png_ms = 0;      ///< of raycast_ms: the 16-bit PNG encoding alone
  /// Predicted depth pixels (after the confidence mask) and those the
  /// consistency filter kept (what was fused), summed over fusions.
  uint64_t depth_pixels_predicted = 0, depth_pixels_fused = 0;
  /// References with no earlier prediction to check them against (fused
  /// one window later, where the next prediction confirms them).
  uint64_t unconfirmed_references = 0;
  double map_job_ms = 0;        ///< whole map job
  uint64_t draco_blocks = 0, draco_bytes = 0, draco_triangles = 0;
};

/// A stored keyframe. Encoded bytes are kept for saving; decoded images only
/// while the keyframe is in the window (they are re-decoded on demand).
struct KeyframeRecord {
  uint64_t id = 0;
  double timestamp = 0;
  SE3 T_world_cam;
  double affine_a = 0, affine_b = 0;
  v1::EncodedImage::Codec codec = v1::EncodedImage::CODEC_UNSPECIFIED;
  std::string image_bytes;
  std::string depth_png;   ///< sensor depth as sent (16-bit PNG), or empty
  double depth_scale = 0;
  double mean_sparse_depth = 0;  ///< Keyframe.mean_sparse_depth (0 = not sent)
  bool marginalized = false;
  bool fused = false;
  std::shared_ptr<const ImageRgb> image;
  std::shared_ptr<const DepthMap> sensor_depth;
};

/// What the map job sends back to the tracking client.
struct MapResult {
  v1::KeyframeStatus status;          ///< of the window's reference keyframe
  /// Statuses of earlier references this job changed (an unconfirmed
  /// reference fused once the next prediction confirmed its depth); sent
  /// before `status`.
  std::vector<v1::KeyframeStatus> earlier_statuses;
  bool has_depth = false;
  v1::RenderedDepth rendered;         ///< at the newest member's pose
  size_t blocks_changed = 0;
  double depth_ms = 0, fusion_ms = 0, meshing_ms = 0, draco_ms = 0, raycast_ms = 0, depth_png_ms = 0;
};

class Session {
 public:
  struct Identity {
    std::string id, client_name, token, viewer_token;
    double created_unix_s = 0;
  };

  /// Validates the requested map parameters against defaults and limits;
  /// `place` (empty: the CPU, or CUDA device 0 and MapDefaults::mvs_engine)
  /// then says where the session runs.
  static StatusOr<std::unique_ptr<Session>> Create(Identity identity, const PinholeCamera& camera,
                                                   const v1::MapParameters& requested, const MapDefaults& defaults,
                                                   const SessionLimits& limits, const SessionPlacer& place = {});
  /// Reads a session saved by Save (its id is the directory's name), placed
  /// by `place` with the saved map's options. The saved block budget is
  /// capped at limits.max_blocks (as Create caps a requested one); a saved
  /// map that holds more blocks than that cap is refused with
  /// FailedPrecondition naming both numbers (loading it would have to drop
  /// saved blocks), its files left as they are.
  static StatusOr<std::unique_ptr<Session>> Load(const std::string& dir, const MapDefaults& defaults,
                                                 const SessionLimits& limits, const SessionPlacer& place = {});

  const Identity& identity() const { return identity_; }
  const std::string& id() const { return identity_.id; }
  const PinholeCamera& camera() const { return camera_; }
  /// The map parameters in effect (no zeros).
  v1::MapParameters map_parameters() const;
  const mesh::MeshCodecOptions& codec() const { return codec_; }
  MeshCache& mesh_cache() { return mesh_cache_; }
  const MeshCache& mesh_cache() const { return mesh_cache_; }
  /// "sensor" or "cva_mvsnet"; "cpu" or "cuda".
  const char* depth_source_name() const { return depth_source_name_; }
  const char* map_device_name() const { return map_device_name_; }
  /// Where the session's GPU work runs: "cuda:K" (its CUDA map's device, or
  /// its MVS engine's when the map is on the CPU), else "cpu".
  const std::string& device() const { return device_; }

  Scheduler::LaneId lane = 0;  ///< set by the owner

  /// A new identity's tokens (after LoadSession).
  void ReplaceTokens(std::string token, std::string viewer_token);

  // ---- lane methods; a non-OK grpc::Status rejects that message only ----
  /// Stores a keyframe of `message_bytes` wire bytes. Over the byte rate:
  /// RESOURCE_EXHAUSTED and *retry_after_s (when given) set to the seconds
  /// until the token bucket holds those bytes (the only refusal that
  /// passes; left 0 otherwise). Larger than the full bucket
  /// (max_bytes_per_s x burst_s): INVALID_ARGUMENT, it can never pass; the
  /// session at max_keyframes: FAILED_PRECONDITION.
  grpc::Status AddKeyframe(const v1::Keyframe& keyframe, size_t message_bytes, double* retry_after_s = nullptr);
  /// Applies the members' poses and builds the window to fuse.
  grpc::Status ApplyWindow(const v1::WindowUpdate& window, KeyframeWindow* out, uint64_t* first_bad_id);
  grpc::Status ApplyMarginalized(const v1::Marginalized& m, uint64_t* first_bad_id);
  /// Depth of the window's reference -> map -> mesh (published) -> ray-cast.
  MapResult RunMapJob(const KeyframeWindow& window);
  /// Writes the session under `dir` (replacing an older save atomically);
  /// returns the bytes written.
  StatusOr<uint64_t> Save(const std::string& dir);
  /// Ids of stored keyframes (ascending).
  std::vector<uint64_t> KeyframeIds() const;
  /// Final map status of every stored keyframe that has one (CODE_FUSED,
  /// CODE_SKIPPED or CODE_ERROR with its message), ascending ids; see the
  /// Track rules in mapping.proto.
  std::vector<v1::KeyframeStatus> FinalStatuses() const;
  /// Keeps a map job's or a cancelled job's status (SKIPPED / ERROR; FUSED
  /// is the record's own flag). Statuses of unknown ids are ignored.
  void RecordMapStatus(const v1::KeyframeStatus& status);
  /// Marks every stored keyframe with an id below `below_id` that has no
  /// final status as CODE_SKIPPED with `reason`; returns those statuses.
  std::vector<v1::KeyframeStatus> SkipUnfinished(uint64_t below_id, const std::string& reason);
  /// The whole mesh (joined block meshes).
  TriangleMesh ExtractMesh();
  /// Publishes the mesh if windows changed it since the last publication
  /// (when ClaimMeshFlush said so).
  void FlushMesh();
  /// Publishes every difference between the map's mesh and what viewers
  /// hold, tolerances aside (end of a Track stream, DownloadMesh, save,
  /// close, expiry).
  void SyncMesh();
  /// The session is closed or expired (after its last save and SyncMesh):
  /// frees its map and its depth source's cache (a CUDA map's and the MVS
  /// features' device memory) and gives its placement's share of the GPU
  /// memory accounting back, at once, even while streams or jobs still hold
  /// this object (a new session may take that room right after the close).
  /// Afterwards only the thread-safe methods and the mesh cache may be
  /// used (no lane method). Idempotent.
  void Retire();

  // ---- thread-safe ----
  void Touch();
  double last_activity_unix_s() const { return last_activity_.load(); }
  void FillInfo(v1::SessionInfo* info) const;
  StageTotals stage_totals() const;
  /// True once when a pending mesh has waited MapDefaults::mesh_interval_s
  /// since the last publication: the caller then posts FlushMesh on the
  /// session's lane (later calls say false until that flush ran).
  bool ClaimMeshFlush();
  /// Gives a claim back when its flush could not be posted or was cancelled.
  void ReleaseMeshFlushClaim() { mesh_flush_claimed_.store(false); }
  std::atomic<int> track_streams{0};
  std::atomic<int> viewer_streams{0};
  /// Set when the session is closed or expired (its streams then end).
  std::atomic<bool> closed{false};

 private:
  Session(Identity identity, const PinholeCamera& camera, const MapDefaults& defaults, const SessionLimits& limits);
  Status InitDepthSource();
  /// Sets device_ from the map and the MVS engine.
  void ResolveDevice();
  /// Size of the depth the depth source fuses (the MVS network's, or the camera's).
  int FusedDepthWidth(int* height) const;
  grpc::Status DecodeRecord(KeyframeRecord* r) const;
  /// Meshes the changed blocks and publishes those BlockSendFilter passes
  /// (exact: every block that differs from its sent copy).
  void PublishMesh(MapResult* timing = nullptr, bool exact = false);
  /// PublishMesh when mesh_interval_s has passed since the last
  /// publication, else marks the mesh pending.
  void PublishMeshIfDue(MapResult* timing);
  /// MapDefaults::mesh_interval_s has passed since the last publication.
  bool MeshIntervalPassed() const;

  Identity identity_;
  mutable std::mutex identity_mutex_;
  PinholeCamera camera_;
  MapDefaults defaults_;
  SessionLimits limits_;
  float max_depth_ = 10.0f;
  int raycast_downsample_ = 1;  ///< resolved MapDefaults::raycast_downsample
  mesh::MeshCodecOptions codec_;
  SessionPlacement placement_;
  std::string device_ = "cpu";
  tsdf::TsdfOptions map_options_;  ///< the map's (kept for map_parameters() after Retire)
  const char* map_device_name_ = "cpu";
  const char* depth_source_name_ = "sensor";
  std::unique_ptr<MapBackend> map_;
  std::unique_ptr<DepthSource> depth_source_;
  DepthConsistencyFilter depth_filter_;  ///< cva_mvsnet only (disabled for sensor depth)
  /// The last reference's predicted pixels that no earlier prediction
  /// confirmed: checked again against the next prediction, and fused where
  /// it confirms them (so the filter looks both ways, one window late).
  struct Recheck {
    uint64_t keyframe_id = 0;
    DepthMap depth;
    PinholeCamera camera;
    std::shared_ptr<const ImageRgb> color;
  };
  std::optional<Recheck> recheck_;
  void FuseRecheck(MapResult* result);
  std::map<uint64_t, KeyframeRecord> keyframes_;
  std::map<uint64_t, v1::KeyframeStatus> map_states_;  ///< SKIPPED / ERROR of keyframes not fused (saved)
  uint64_t published_generation_ = 0;
  MeshCache mesh_cache_;
  // Mesh publication pacing (MapDefaults::mesh_interval_s): steady-clock
  // seconds of the last publication, windows not yet published, a flush
  // claimed by the server's housekeeping and not yet run.
  std::atomic<double> last_mesh_publish_s_{-1e300};
  std::atomic<bool> mesh_pending_{false}, mesh_flush_claimed_{false};
  BlockSendFilter send_filter_{0.0};  ///< what viewers hold, per block
  uint64_t exact_generation_ = 0;     ///< map generation of the last exact publication
  uint64_t publish_version_ = 0;      ///< version of the blocks last published (the cache's generation)
  // Byte-rate token bucket (bytes; steady-clock seconds of its last refill).
  double bucket_bytes_ = 0, bucket_time_s_ = 0;
  // Counters read by FillInfo.
  std::atomic<uint64_t> num_keyframes_{0}, num_fused_{0}, num_map_blocks_{0};
  std::atomic<double> last_activity_{0};
  mutable std::mutex totals_mutex_;
  StageTotals totals_;
};

/// MapDefaults::raycast_downsample in effect: `configured` when > 0, else
/// (auto) camera size / fused depth size, rounded down, at least 1.
int ResolveRaycastDownsample(int configured, const PinholeCamera& camera, int fused_width, int fused_height);

/// Wall-clock seconds since the epoch.
double NowUnixSeconds();
/// 128 random bits as 32 lower-case hex digits.
std::string RandomHex128();

}  // namespace tandem::service
