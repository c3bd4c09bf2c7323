// Small rendered sequences for the VO tests (in memory, no files).
#pragma once

#include <cstdint>
#include <vector>

#include "tandem/common/camera.h"
#include "tandem/common/geometry.h"
#include "tandem/common/image.h"

namespace tandem::vo::testing {

struct TestFrame {
  ImageF gray;
  DepthMap depth;
  SE3 T_world_cam;
  double timestamp = 0.0;
};

struct TestSequence {
  PinholeCamera camera;
  std::vector<TestFrame> frames;
};

/// Renders `num_frames` frames (640x480 unless `scale` < 1) of the scene and
/// hand-held trajectory of `seed`; `photometric` applies the project's
/// photometric preset (exposure changes, vignette, gamma, noise, blur).
TestSequence RenderTestSequence(uint64_t seed, int num_frames, bool photometric = false);

/// Renders the scene of `seed` at the given camera poses (clean, 640x480).
TestSequence RenderAtPoses(uint64_t seed, const std::vector<SE3>& poses, double fps = 30.0);

/// Translation (m) and rotation (deg) difference of two poses.
double TranslationError(const SE3& a, const SE3& b);
double RotationErrorDeg(const SE3& a, const SE3& b);

}  // namespace tandem::vo::testing
