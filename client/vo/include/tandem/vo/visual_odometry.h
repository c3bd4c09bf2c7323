// The client's visual odometry: a tracking thread (every frame against the
// newest keyframe) and a mapping thread (point tracing, keyframes, windowed
// bundle adjustment, marginalization), connected by bounded queues. The
// tracker never waits for the mapper in real-time mode (frames are dropped
// when it falls behind the input), so runs differ with thread timing.
// Offline mode processes every frame; the mapper traces points beside the
// tracker and the tracker waits for each keyframe's optimization at a fixed
// frame (offline_keyframe_lag frames later), which makes runs repeatable.
//
// Outputs: the pose of every tracked frame and of every keyframe (TUM
// trajectories, VO scale), and a KeyframeMessage each time the window
// changes (what the mapping server needs), via a callback.
//
// Dense depth from outside (the server's TSDF ray-cast for a keyframe, in
// its frame and VO scale) enters through SetDenseDepth() or a provider
// callback; the DepthMode says how the tracker combines it with sparse VO
// depth. It may come late (after newer keyframes), partial or not at all:
// the mapper thread keeps the latest map with its render pose, rebuilds the
// tracking reference from it when it arrives (warped into the reference
// keyframe's camera when that is a newer keyframe than the one rendered) and
// warps it into every new reference until a newer map arrives; the tracker
// swaps the rebuilt reference in at its next frame, never waiting for it.
#pragma once

#include <functional>
#include <memory>
#include <string>
#include <vector>

#include "tandem/common/camera.h"
#include "tandem/common/geometry.h"
#include "tandem/common/image.h"
#include "tandem/common/io.h"
#include "tandem/common/status.h"
#include "tandem/vo/coarse_tracker.h"
#include "tandem/vo/dense_depth.h"
#include "tandem/vo/initializer.h"
#include "tandem/vo/photometric.h"
#include "tandem/vo/points.h"
#include "tandem/vo/window.h"

namespace tandem::vo {

struct VoOptions {
  TrackerOptions tracker;
  PointSelectorOptions points;
  TracerOptions tracer;
  WindowOptions window;
  InitializerOptions initializer;
  /// TANDEM's combined buffer: sparse VO depth first, a handed-in dense map
  /// (the server's ray-cast) elsewhere; without a map it tracks as sparse.
  DepthMode depth_mode = DepthMode::kCombined;
  bool real_time = false;        ///< never block the tracker; drop frames when behind
  int input_queue_capacity = 2;  ///< frames waiting for the tracker
  /// Offline mode: frames tracked against the previous reference while the
  /// mapper optimizes a new keyframe (0 = wait at once). A fixed count, so
  /// offline runs stay repeatable. -1: never wait, take the new reference
  /// when the mapper has it (threaded as in real time, but no frame is
  /// dropped; runs differ through thread timing).
  int offline_keyframe_lag = 2;
  bool smooth_input = true;      ///< 3x3 binomial pre-filter (see SmoothBinomial3)
  /// Keyframe criteria (DSO), in px at 640x480 (scaled with w + h): a new
  /// keyframe when translation_flow / kf_translation_flow_px + flow /
  /// kf_flow_px + |log alpha| / kf_log_brightness >= 1, or the residual
  /// exceeds kf_rmse_factor times the first one against this keyframe.
  double kf_translation_flow_px = 25.0;
  double kf_flow_px = 50.0;
  double kf_log_brightness = 0.5;
  double kf_rmse_factor = 2.0;
  /// Tracking loss: no hypothesis converged, or rmse above this factor
  /// times the first rmse against the keyframe and above lost_min_rmse.
  double lost_rmse_factor = 4.0;
  double lost_min_rmse = 25.0;
  bool verbose = true;  ///< log initialisation, keyframes and resets to stderr

  Status Validate() const;
};

/// One member of the window, as sent to the server.
struct WindowMember {
  int keyframe_id = 0;
  SE3 T_world_cam;
  AffineLight light;
};

/// Emitted after each window change (new keyframe optimized, old ones gone).
struct KeyframeMessage {
  int keyframe_id = 0;       ///< the newest keyframe
  /// The map it belongs to: 0 until the first tracking reset, then one more
  /// after each. Keyframes of different maps are in unrelated world frames
  /// and scales (a reset re-initialises from scratch); ids keep increasing.
  int map_index = 0;
  size_t frame_index = 0;
  double timestamp = 0.0;
  ImageF image;              ///< its input grey image
  PinholeCamera camera;
  SE3 T_world_cam;
  AffineLight light;
  double exposure = 0.0;
  std::vector<WindowMember> window;      ///< all keyframes in the window, oldest first
  std::vector<int> marginalized_ids;     ///< keyframes that left with this change
  std::vector<SparseDepthPoint> sparse_depth;  ///< active points seen from the newest keyframe
};

struct VoStats {
  size_t frames_in = 0, frames_tracked = 0, frames_dropped = 0;
  size_t keyframes = 0, resets = 0, init_failures = 0;
  double tracking_ms_total = 0;  ///< coarse tracking (all hypotheses)
  double frame_ms_total = 0;     ///< tracker thread per frame (preprocess + track + decide)
  double ba_ms_total = 0;        ///< Ceres optimize per keyframe
  double mapping_kf_ms_total = 0;  ///< whole keyframe job (trace, activate, BA, marginalize, reference)
  double trace_ms_total = 0;
  size_t trace_jobs = 0;
  /// CPU time of the calling thread (what the wall-clock totals above
  /// become on a machine shared with other work).
  double tracking_cpu_ms_total = 0, frame_cpu_ms_total = 0, ba_cpu_ms_total = 0, mapping_kf_cpu_ms_total = 0;
  /// Active points in the window after each keyframe's optimization (sum
  /// over keyframes; divide by `keyframes`).
  size_t active_points_total = 0;
  /// Dense depth: maps handed in (SetDenseDepth), dropped (stale, replaced
  /// before use, wrong size, unknown keyframe, sparse mode), used for the
  /// reference of their own keyframe and warped into a newer one.
  size_t dense_maps_in = 0, dense_maps_dropped = 0, dense_same_keyframe = 0, dense_warped = 0;
  /// Tracking references built (new keyframes and dense rebuilds), the
  /// level-0 pixels they track with by depth source (sums), and the time
  /// the dense rebuilds took on the mapper thread.
  size_t references_built = 0, reference_rebuilds = 0, reference_sparse_px_total = 0, reference_dense_px_total = 0;
  double reference_rebuild_ms_total = 0;
};

class VisualOdometry {
 public:
  using KeyframeCallback = std::function<void(const KeyframeMessage&)>;
  /// Called on the mapping thread for a new keyframe; returns a dense depth
  /// map in its frame and VO scale (or an empty map). Synchronous: the
  /// map is there when the keyframe's reference is built (tests, sensors).
  using DenseDepthProvider = std::function<DepthMap(const KeyframeMessage&)>;

  static StatusOr<std::unique_ptr<VisualOdometry>> Create(const PinholeCamera& camera, const VoOptions& options,
                                                          PhotometricCalibration calibration = {});
  ~VisualOdometry();

  void SetKeyframeCallback(KeyframeCallback cb);
  void SetDenseDepthProvider(DenseDepthProvider provider);
  /// Dense depth rendered at T_world_render (e.g. the server's ray-cast for
  /// keyframe `keyframe_id` at the pose the server had for it): z-depth of
  /// this VO's camera (same intrinsics and size; 0 = none), VO scale and
  /// world frame. Thread-safe and cheap (stores the map and wakes the mapper
  /// thread; call it from a network callback). Latest wins: a map for an
  /// older keyframe than one already handed in is dropped, and only the
  /// newest map is kept. The mapper rebuilds the tracking reference with it
  /// (depth_mode combined or dense; ignored in sparse): directly when
  /// `keyframe_id` is still the reference, else warped from T_world_render
  /// into the reference keyframe's camera (WarpDepth), and it keeps warping
  /// it into each new reference until a newer map arrives. Maps for
  /// keyframes from before a tracking reset are dropped.
  void SetDenseDepth(int keyframe_id, const SE3& T_world_render, DepthMap depth);
  /// The same, rendered at the keyframe's own pose (its current estimate
  /// when the map is processed; dropped if the keyframe is unknown).
  void SetDenseDepth(int keyframe_id, DepthMap depth);

  /// Feeds a frame (grey, [0, 255], undistorted, the camera's size).
  /// `exposure` 0 = unknown. Offline: blocks while the input queue is full.
  void AddFrame(const ImageF& gray, double timestamp, double exposure = 0.0, size_t index = SIZE_MAX);
  /// Processes everything queued and stops the threads.
  void Finish();

  /// Tracked frames with the latest keyframe estimates (valid after Finish;
  /// a snapshot before).
  Trajectory FrameTrajectory() const;
  Trajectory KeyframeTrajectory() const;
  VoStats stats() const;
  bool initialized() const;

 private:
  VisualOdometry();
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace tandem::vo
