// Sequence-level photometric effects: exposure changes over time,
// vignetting, response curve, noise and motion blur. The Renderer applies
// one frame's PhotometricParams; this header turns sequence options into
// per-frame parameters.
#pragma once

#include <cstdint>
#include <vector>

#include "tandem/common/geometry.h"
#include "tandem/common/status.h"
#include "tandem/render/renderer.h"

namespace tandem::render {

/// Photometric options of a sequence. The defaults are all off (clean).
struct PhotometricOptions {
  /// Smooth exposure variation: log-gain = amplitude * (sum of two slow
  /// sinusoids with period ~exposure_period_s), normalised to [-1, 1].
  double exposure_log_amplitude = 0.0;
  double exposure_period_s = 6.0;
  /// Sudden exposure steps: probability per frame, and the largest |log
  /// factor| of one step (the step size is uniform in +-max).
  double exposure_step_probability = 0.0;
  double exposure_step_max_log = 0.3;
  double vignetting_strength = 0.0;  ///< see PhotometricParams
  double gamma = 1.0;                ///< see PhotometricParams
  double noise_sigma = 0.0;          ///< 8-bit levels
  /// Motion blur: views averaged per frame (1 = off) over this fraction of
  /// the frame interval, centred on the frame time.
  int motion_blur_samples = 1;
  double shutter_fraction = 0.5;

  Status Validate() const;
  bool HasMotionBlur() const { return motion_blur_samples > 1 && shutter_fraction > 0.0; }
};

/// The project's "photometric" preset: smooth exposure changes with rare
/// steps, vignetting 0.3, gamma 2.2, noise sigma 2, motion blur 5 samples
/// over half the frame interval.
PhotometricOptions PhotometricPreset();

/// Exposure gain of each frame (exp of the log-gain; 1.0 everywhere when
/// exposure changes are off). Deterministic from the seed.
std::vector<double> GenerateExposureGains(const PhotometricOptions& options, int num_frames, double fps,
                                          uint64_t seed);

/// The renderer parameters of frame `index` (noise seed drawn from `seed`
/// and the index).
PhotometricParams FrameParams(const PhotometricOptions& options, double exposure_gain, uint64_t seed, int index);

/// Poses of the motion-blur samples of frame `index`: uniformly spaced over
/// [t - f/2, t + f/2] frame intervals (f = shutter_fraction), interpolated
/// with Interpolate() between neighbouring poses (clamped at the ends).
/// Empty when motion blur is off.
std::vector<SE3> ShutterPoses(const std::vector<SE3>& poses, int index, const PhotometricOptions& options);

}  // namespace tandem::render
