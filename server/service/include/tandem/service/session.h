// One mapping session: its keyframe store, TSDF map, mesh cache, limits and
// files. The gRPC layer (mapping_server.cpp) owns sessions and runs every
// method marked "lane" as a job of the session's scheduler lane, so those
// never run concurrently with each other; the other methods are thread-safe.
#pragma once

#include <atomic>
#include <cstdint>
#include <map>
#include <memory>
#include <mutex>
#include <string>
#include <vector>

#include <grpcpp/support/status.h>

#include "tandem/common/camera.h"
#include "tandem/common/geometry.h"
#include "tandem/mesh/mesh_codec.h"
#include "tandem/service/depth_source.h"
#include "tandem/service/mesh_cache.h"
#include "tandem/service/scheduler.h"
#include "tandem/tsdf/tsdf_map.h"
#include "tandem/v1/mapping.pb.h"

namespace tandem::service {

/// Limits of one session (0 = unlimited where noted).
struct SessionLimits {
  int max_keyframes = 10000;           ///< stored keyframes
  int max_blocks = 200000;             ///< TSDF blocks (6 KiB each); caps MapParameters.max_blocks
  double max_bytes_per_s = 64e6;       ///< received keyframe bytes per second (token bucket), 0 = unlimited
  double burst_s = 2.0;                ///< bucket size in seconds of max_bytes_per_s
  int max_window = 32;                 ///< members of a WindowUpdate
  Status Validate() const;
};

/// Server defaults for MapParameters fields left at 0, and the map work.
struct MapDefaults {
  tsdf::TsdfOptions tsdf;              ///< voxel, truncation, max weight, depth range, policy
  int map_threads = 1;                 ///< CPU threads per map job (scheduler workers run in parallel)
  int mesh_steps_per_voxel = mesh::kDefaultStepsPerVoxel;
  float min_confidence = 0.5f;         ///< depth pixels below this confidence are not fused
  Status Validate() const;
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
  bool marginalized = false;
  bool fused = false;
  std::shared_ptr<const ImageRgb> image;
  std::shared_ptr<const DepthMap> sensor_depth;
};

/// What the map job sends back to the tracking client.
struct MapResult {
  v1::KeyframeStatus status;          ///< of the window's reference keyframe
  bool has_depth = false;
  v1::RenderedDepth rendered;         ///< at the newest member's pose
  size_t blocks_changed = 0;
};

class Session {
 public:
  struct Identity {
    std::string id, client_name, token, viewer_token;
    double created_unix_s = 0;
  };

  /// Validates the requested map parameters against defaults and limits.
  static StatusOr<std::unique_ptr<Session>> Create(Identity identity, const PinholeCamera& camera,
                                                   const v1::MapParameters& requested, const MapDefaults& defaults,
                                                   const SessionLimits& limits);
  /// Reads a session saved by Save (its id is the directory's name).
  static StatusOr<std::unique_ptr<Session>> Load(const std::string& dir, const MapDefaults& defaults,
                                                 const SessionLimits& limits);

  const Identity& identity() const { return identity_; }
  const std::string& id() const { return identity_.id; }
  const PinholeCamera& camera() const { return camera_; }
  /// The map parameters in effect (no zeros).
  v1::MapParameters map_parameters() const;
  const mesh::MeshCodecOptions& codec() const { return codec_; }
  MeshCache& mesh_cache() { return mesh_cache_; }
  const MeshCache& mesh_cache() const { return mesh_cache_; }

  Scheduler::LaneId lane = 0;  ///< set by the owner

  /// A new identity's tokens (after LoadSession).
  void ReplaceTokens(std::string token, std::string viewer_token);

  // ---- lane methods; a non-OK grpc::Status rejects that message only ----
  grpc::Status AddKeyframe(const v1::Keyframe& keyframe, size_t message_bytes);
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

  // ---- thread-safe ----
  void Touch();
  double last_activity_unix_s() const { return last_activity_.load(); }
  void FillInfo(v1::SessionInfo* info) const;
  std::atomic<int> track_streams{0};
  std::atomic<int> viewer_streams{0};
  /// Set when the session is closed or expired (its streams then end).
  std::atomic<bool> closed{false};

 private:
  Session(Identity identity, const PinholeCamera& camera, const MapDefaults& defaults, const SessionLimits& limits);
  grpc::Status DecodeRecord(KeyframeRecord* r) const;
  void PublishMesh();

  Identity identity_;
  mutable std::mutex identity_mutex_;
  PinholeCamera camera_;
  MapDefaults defaults_;
  SessionLimits limits_;
  float max_depth_ = 10.0f;
  mesh::MeshCodecOptions codec_;
  std::unique_ptr<tsdf::TsdfMap> map_;
  std::unique_ptr<DepthSource> depth_source_;
  std::map<uint64_t, KeyframeRecord> keyframes_;
  std::map<uint64_t, v1::KeyframeStatus> map_states_;  ///< SKIPPED / ERROR of keyframes not fused (saved)
  uint64_t published_generation_ = 0;
  MeshCache mesh_cache_;
  // Byte-rate token bucket.
  double bucket_bytes_ = 0, bucket_time_s_ = 0;
  // Counters read by FillInfo.
  std::atomic<uint64_t> num_keyframes_{0}, num_fused_{0}, num_map_blocks_{0};
  std::atomic<double> last_activity_{0};
};

/// Wall-clock seconds since the epoch.
double NowUnixSeconds();
/// 128 random bits as 32 lower-case hex digits.
std::string RandomHex128();

}  // namespace tandem::service
