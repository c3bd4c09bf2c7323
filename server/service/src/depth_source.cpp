#include "tandem/service/depth_source.h"

namespace tandem::service {

StatusOr<WindowDepth> SensorDepthSource::Estimate(const KeyframeWindow& window) {
  if (window.keyframes.empty()) return InvalidArgument("empty keyframe window");
  const WindowKeyframe& ref = window.reference();
  if (!ref.sensor_depth) {
    return FailedPrecondition("keyframe " + std::to_string(ref.id) +
                              " carries no sensor depth, and no depth predictor (MVS) is available on this server");
  }
  WindowDepth out;
  out.depth = *ref.sensor_depth;
  return out;
}

}  // namespace tandem::service
