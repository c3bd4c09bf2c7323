// An image pyramid with gradients and per-level intrinsics: what the
// tracker, the point tracer and the bundle adjustment sample.
#pragma once

#include <vector>

#include "tandem/common/camera.h"
#include "tandem/common/image.h"

namespace tandem::vo {

struct FramePyramid {
  std::vector<ImageF> image;          ///< level 0 = input, each level halved
  std::vector<ImageF> gx, gy;         ///< central-difference gradients per level
  std::vector<PinholeCamera> camera;  ///< intrinsics per level

  int levels() const { return int(image.size()); }
  /// Builds `levels` levels (>= 1) of `image` seen by `camera` (same size).
  static FramePyramid Build(const ImageF& image, const PinholeCamera& camera, int levels);
};

/// 3x3 binomial smoothing (sigma ~0.7 px; border pixels copied). Removes
/// the aliasing of unfiltered renderings, which biases the affine brightness
/// estimate (interpolated steps regress towards the mean).
ImageF SmoothBinomial3(const ImageF& image);

/// Bilinear sample of value and gradient at (x, y) of level `level`; the
/// caller guarantees 1 <= x < w-2, 1 <= y < h-2.
struct Sample3 {
  float value, gx, gy;
};
inline Sample3 SampleWithGradient(const FramePyramid& p, int level, float x, float y) {
  const int ix = int(x), iy = int(y);
  const float fx = x - ix, fy = y - iy;
  const float w00 = (1 - fx) * (1 - fy), w10 = fx * (1 - fy), w01 = (1 - fx) * fy, w11 = fx * fy;
  auto s = [&](const ImageF& img) {
    const float* r0 = img.row(iy) + ix;
    const float* r1 = img.row(iy + 1) + ix;
    return w00 * r0[0] + w10 * r0[1] + w01 * r1[0] + w11 * r1[1];
  };
  return {s(p.image[level]), s(p.gx[level]), s(p.gy[level])};
}

}  // namespace tandem::vo
