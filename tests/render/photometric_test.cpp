#include "tandem/render/photometric.h"

#include <cmath>

#include <gtest/gtest.h>

namespace tandem::render {
namespace {

TEST(renderPhotometric, ExposureGainsOffOnAndSteps) {
  const std::vector<double> off = GenerateExposureGains(PhotometricOptions{}, 100, 30.0, 1);
  ASSERT_EQ(off.size(), 100u);
  for (double g : off) EXPECT_EQ(g, 1.0);

  PhotometricOptions smooth;
  smooth.exposure_log_amplitude = 0.3;
  const std::vector<double> gains = GenerateExposureGains(smooth, 300, 30.0, 1);
  double lo = 1e9, hi = 0, max_jump = 0;
  for (size_t i = 0; i < gains.size(); ++i) {
    lo = std::min(lo, gains[i]);
    hi = std::max(hi, gains[i]);
    if (i > 0) max_jump = std::max(max_jump, std::abs(std::log(gains[i] / gains[i - 1])));
  }
  EXPECT_GE(lo, std::exp(-0.3) - 1e-12);
  EXPECT_LE(hi, std::exp(0.3) + 1e-12);
  EXPECT_GT(std::log(hi / lo), 0.2);  // actually varies
  EXPECT_LT(max_jump, 0.05);          // and smoothly
  EXPECT_EQ(gains, GenerateExposureGains(smooth, 300, 30.0, 1));

  PhotometricOptions steps = smooth;
  steps.exposure_step_probability = 0.05;
  steps.exposure_step_max_log = 0.5;
  const std::vector<double> stepped = GenerateExposureGains(steps, 300, 30.0, 1);
  int jumps = 0;
  for (size_t i = 1; i < stepped.size(); ++i) jumps += std::abs(std::log(stepped[i] / stepped[i - 1])) > 0.06;
  EXPECT_GT(jumps, 3);
}

TEST(renderPhotometric, PresetFrameParamsAndValidation) {
  const PhotometricOptions preset = PhotometricPreset();
  EXPECT_TRUE(preset.Validate().ok());
  EXPECT_TRUE(preset.HasMotionBlur());
  const PhotometricParams p0 = FrameParams(preset, 1.2, 5, 0), p1 = FrameParams(preset, 1.2, 5, 1);
  EXPECT_EQ(p0.exposure_gain, 1.2);
  EXPECT_EQ(p0.gamma, preset.gamma);
  EXPECT_NE(p0.noise_seed, p1.noise_seed);
  EXPECT_TRUE(p0.Validate().ok());
  EXPECT_TRUE(FrameParams(PhotometricOptions{}, 1.0, 5, 0).IsClean());

  PhotometricOptions bad;
  bad.gamma = 9;
  EXPECT_NE(bad.Validate().message().find("PhotometricOptions.gamma"), std::string::npos) << bad.Validate().message();
  bad = PhotometricOptions{};
  bad.motion_blur_samples = 0;
  EXPECT_NE(bad.Validate().message().find("motion_blur_samples"), std::string::npos);
  bad = PhotometricOptions{};
  bad.exposure_step_probability = 2;
  EXPECT_NE(bad.Validate().message().find("exposure_step_probability"), std::string::npos);
}

TEST(renderPhotometric, ShutterPosesSpanTheShutterAroundTheFrame) {
  std::vector<SE3> poses;
  for (int i = 0; i < 5; ++i) poses.push_back(SE3(Eigen::Quaterniond::Identity(), Vec3(0.1 * i, 0, 0)));
  PhotometricOptions o;
  EXPECT_TRUE(ShutterPoses(poses, 2, o).empty());
  o.motion_blur_samples = 5;
  o.shutter_fraction = 0.5;
  const std::vector<SE3> s = ShutterPoses(poses, 2, o);
  ASSERT_EQ(s.size(), 5u);
  EXPECT_NEAR(s.front().translation().x(), 0.2 - 0.025, 1e-12);
  EXPECT_NEAR(s[2].translation().x(), 0.2, 1e-12);
  EXPECT_NEAR(s.back().translation().x(), 0.2 + 0.025, 1e-12);
  // Clamped at the ends of the sequence.
  EXPECT_NEAR(ShutterPoses(poses, 4, o).back().translation().x(), 0.4, 1e-12);
}

}  // namespace
}  // namespace tandem::render
