#include "tandem/render/photometric.h"

#include <algorithm>
#include <cmath>

#include "tandem/render/random.h"

namespace tandem::render {

Status PhotometricOptions::Validate() const {
  if (!(exposure_log_amplitude >= 0.0 && exposure_log_amplitude <= 3.0)) {
    return InvalidArgument("PhotometricOptions.exposure_log_amplitude: must lie in [0, 3]");
  }
  if (!(exposure_period_s > 0.1 && exposure_period_s <= 1e4)) {
    return InvalidArgument("PhotometricOptions.exposure_period_s: must lie in (0.1, 1e4] s");
  }
  if (!(exposure_step_probability >= 0.0 && exposure_step_probability <= 1.0)) {
    return InvalidArgument("PhotometricOptions.exposure_step_probability: must lie in [0, 1]");
  }
  if (!(exposure_step_max_log >= 0.0 && exposure_step_max_log <= 3.0)) {
    return InvalidArgument("PhotometricOptions.exposure_step_max_log: must lie in [0, 3]");
  }
  PhotometricParams params;
  params.vignetting_strength = vignetting_strength;
  params.gamma = gamma;
  params.noise_sigma = noise_sigma;
  const Status s = params.Validate();
  if (!s.ok()) {
    // Same ranges as the per-frame parameters; name this struct's field.
    std::string message = s.message();
    message.replace(0, std::string("PhotometricParams").size(), "PhotometricOptions");
    return InvalidArgument(message);
  }
  if (motion_blur_samples < 1 || motion_blur_samples > 64) {
    return InvalidArgument("PhotometricOptions.motion_blur_samples: must lie in [1, 64]");
  }
  if (!(shutter_fraction >= 0.0 && shutter_fraction <= 1.0)) {
    return InvalidArgument("PhotometricOptions.shutter_fraction: must lie in [0, 1]");
  }
  return Status::Ok();
}

PhotometricOptions PhotometricPreset() {
  PhotometricOptions o;
  o.exposure_log_amplitude = 0.3;
  o.exposure_period_s = 6.0;
  o.exposure_step_probability = 0.01;
  o.exposure_step_max_log = 0.3;
  o.vignetting_strength = 0.3;
  o.gamma = 2.2;
  o.noise_sigma = 2.0;
  o.motion_blur_samples = 5;
  o.shutter_fraction = 0.5;
  return o;
}

std::vector<double> GenerateExposureGains(const PhotometricOptions& options, int num_frames, double fps,
                                          uint64_t seed) {
  constexpr double kTwoPi = 6.283185307179586;
  Rng rng(MixSeed(seed, 0xE0E0));
  const double phase1 = rng.Uniform(0.0, kTwoPi), phase2 = rng.Uniform(0.0, kTwoPi);
  std::vector<double> gains(size_t(std::max(0, num_frames)), 1.0);
  double step_log = 0.0;
  for (int i = 0; i < num_frames; ++i) {
    const double t = i / fps;
    const double smooth = 0.6 * std::sin(kTwoPi * t / options.exposure_period_s + phase1) +
                          0.4 * std::sin(kTwoPi * t / (0.37 * options.exposure_period_s) + phase2);
    // Draw both numbers every frame so the step pattern does not depend on p.
    const double u = rng.Uniform(), step = rng.Uniform(-1.0, 1.0);
    if (i > 0 && u < options.exposure_step_probability) {
      // Steps stay within +-1 in log (a factor e) of the smooth curve.
      step_log = std::clamp(step_log + step * options.exposure_step_max_log, -1.0, 1.0);
    }
    gains[size_t(i)] = std::exp(options.exposure_log_amplitude * smooth + step_log);
  }
  return gains;
}

PhotometricParams FrameParams(const PhotometricOptions& options, double exposure_gain, uint64_t seed, int index) {
  PhotometricParams p;
  p.exposure_gain = exposure_gain;
  p.vignetting_strength = options.vignetting_strength;
  p.gamma = options.gamma;
  p.noise_sigma = options.noise_sigma;
  p.noise_seed = MixSeed(seed, 0x40000000ull + uint64_t(index));
  return p;
}

std::vector<SE3> ShutterPoses(const std::vector<SE3>& poses, int index, const PhotometricOptions& options) {
  std::vector<SE3> out;
  if (!options.HasMotionBlur() || poses.empty()) return out;
  const int n = options.motion_blur_samples;
  const int last = int(poses.size()) - 1;
  const SE3& center = poses[size_t(index)];
  for (int k = 0; k < n; ++k) {
    const double offset = options.shutter_fraction * (double(k) / (n - 1) - 0.5);  // in frame intervals
    if (offset >= 0.0) {
      out.push_back(Interpolate(center, poses[size_t(std::min(index + 1, last))], offset));
    } else {
      out.push_back(Interpolate(center, poses[size_t(std::max(index - 1, 0))], -offset));
    }
  }
  return out;
}

}  // namespace tandem::render
