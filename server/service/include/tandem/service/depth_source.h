// Where the depth fused for a keyframe window comes from.
//
// After each window update the scheduler asks the session's DepthSource for
// the depth of the window's reference keyframe (the second-newest member,
// as in TANDEM: it has neighbours on both sides in time; a window of one
// keyframe uses that keyframe), and fuses it at that keyframe's latest
// window pose.
//
// Implementations:
//  - SensorDepthSource (here): the depth the client measured with the
//    keyframe (Keyframe.sensor_depth, RGB-D cameras), passed through as is.
//  - CvaMvsNetDepthSource (mvs_depth_source.h): predicts the reference
//    keyframe's depth and confidence with CVA-MVSNet (server/mvs) from the
//    window's images and poses, at the network's resolution.
// The server's config chooses one for every session (depth_source:
// sensor | cva_mvsnet). A session calls its source from its scheduler lane
// only, so a source needs no locking of its own per-session state.
#pragma once

#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "tandem/common/camera.h"
#include "tandem/common/geometry.h"
#include "tandem/common/image.h"
#include "tandem/common/status.h"

namespace tandem::service {

/// One keyframe of a window, as the session stores it. Images are shared and
/// immutable once stored.
struct WindowKeyframe {
  uint64_t id = 0;
  SE3 T_world_cam;  ///< the window's (latest) pose of this keyframe
  double affine_a = 0, affine_b = 0;  ///< DSO affine brightness: I' = exp(a) (I - b)
  std::shared_ptr<const ImageRgb> image;         ///< decoded keyframe image
  std::shared_ptr<const DepthMap> sensor_depth;  ///< z-depth from the client's sensor, or null
  double mean_sparse_depth = 0;  ///< mean VO sparse-point depth the client sent (0 = unknown)
};

/// A keyframe window: members oldest first, all seen by the same camera.
struct KeyframeWindow {
  PinholeCamera camera;
  std::vector<WindowKeyframe> keyframes;

  /// Index of the reference keyframe (second-newest; 0 for a single member).
  size_t reference_index() const { return keyframes.size() >= 2 ? keyframes.size() - 2 : 0; }
  const WindowKeyframe& reference() const { return keyframes[reference_index()]; }
  const WindowKeyframe& newest() const { return keyframes.back(); }
};

/// Depth of the reference keyframe, in its camera (the window's, or a
/// resampled one: see `camera`).
struct WindowDepth {
  DepthMap depth;       ///< z-depth, 0 = none
  ImageF confidence;    ///< in [0, 1] per pixel; empty = all ones
  /// Intrinsics of `depth` when it is not at the window camera's size (MVS
  /// at reduced resolution); then `color` is the reference image at that size.
  std::optional<PinholeCamera> camera;
  std::shared_ptr<const ImageRgb> color;
  double predicted_max_depth = 0;  ///< largest predicted depth (MVS), 0 = n/a
};

class DepthSource {
 public:
  virtual ~DepthSource() = default;
  /// A short name for logs ("sensor", "cva_mvsnet").
  virtual const char* name() const = 0;
  /// Depth of window.reference(). FailedPrecondition when this source cannot
  /// produce depth for that window (the keyframe is then reported as not
  /// fused, with the message); other errors are internal.
  virtual StatusOr<WindowDepth> Estimate(const KeyframeWindow& window) = 0;
  /// A keyframe was stored (MVS computes and caches its features here).
  /// An error is logged by the caller; the keyframe stays stored.
  virtual Status OnKeyframe(const WindowKeyframe& keyframe) {
    (void)keyframe;
    return Status::Ok();
  }
  /// Fewer window members than this: the reference waits for a later window
  /// (its status is CODE_SKIPPED, not an error). MVS needs 2.
  virtual size_t min_window_size() const { return 1; }
  /// The keyframe left the window for good (cached data may be dropped).
  virtual void Forget(uint64_t keyframe_id) { (void)keyframe_id; }
};

/// Fuses the depth the client measured with the reference keyframe.
class SensorDepthSource final : public DepthSource {
 public:
  const char* name() const override { return "sensor"; }
  StatusOr<WindowDepth> Estimate(const KeyframeWindow& window) override;
};

}  // namespace tandem::service
