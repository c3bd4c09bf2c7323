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
//  - CVA-MVSNet (server/mvs, to come): predicts the reference keyframe's
//    depth and confidence from the window's images and poses. It will plug in
//    as a second implementation of this interface, selected per session.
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

/// Depth of the reference keyframe, in its camera (same size as its image).
struct WindowDepth {
  DepthMap depth;       ///< z-depth, 0 = none
  ImageF confidence;    ///< in [0, 1] per pixel; empty = all ones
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
};

/// Fuses the depth the client measured with the reference keyframe.
class SensorDepthSource final : public DepthSource {
 public:
  const char* name() const override { return "sensor"; }
  StatusOr<WindowDepth> Estimate(const KeyframeWindow& window) override;
};

}  // namespace tandem::service
