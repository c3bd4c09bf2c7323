#include "tandem/render/trajectory.h"

#include <cmath>

#include <gtest/gtest.h>

namespace tandem::render {
namespace {

// (d) Hand-held-like motion: always translating, smooth, inside free space.
TEST(renderTrajectory, TranslatesSmoothlyInsideFreeSpace) {
  for (uint64_t seed : {1, 2, 3, 4}) {
    const Scene scene = GenerateScene(SceneOptions{}, seed).value();
    TrajectoryOptions options;
    options.num_frames = 450;
    const StatusOr<std::vector<SE3>> poses = GenerateTrajectory(scene, options, seed);
    ASSERT_TRUE(poses.ok()) << poses.status().ToString();
    ASSERT_EQ(poses->size(), 450u);
    const double dt = 1.0 / options.fps;
    double path = 0, max_accel = 0, max_rate = 0, min_step = 1e9;
    for (size_t i = 0; i < poses->size(); ++i) {
      const SE3& T = (*poses)[i];
      EXPECT_GE(scene.Clearance(T.translation()), options.clearance_m) << "seed " << seed << " frame " << i;
      // Orthonormal, right-handed rotation.
      EXPECT_NEAR(T.rotation().determinant(), 1.0, 1e-9);
      if (i == 0) continue;
      const SE3& P = (*poses)[i - 1];
      const double step = (T.translation() - P.translation()).norm();
      min_step = std::min(min_step, step);
      path += step;
      max_rate = std::max(max_rate, RotationAngle(P.inverse() * T) / dt);
      if (i + 1 < poses->size()) {
        const Vec3 accel = ((*poses)[i + 1].translation() - 2 * T.translation() + P.translation()) / (dt * dt);
        max_accel = std::max(max_accel, accel.norm());
      }
    }
    const double mean_speed = path / (dt * double(poses->size() - 1));
    EXPECT_GT(min_step, 0.1 * options.speed_mps * dt) << "seed " << seed << ": a frame barely translates";
    EXPECT_GT(mean_speed, 0.3) << "seed " << seed;
    EXPECT_LT(mean_speed, 0.6) << "seed " << seed;
    EXPECT_LT(max_accel, 2.0) << "seed " << seed;
    EXPECT_LT(max_rate, 1.5) << "seed " << seed << " rad/s";
    std::printf("seed %llu: mean speed %.3f m/s, min step %.4f m, max accel %.3f m/s^2, max rate %.3f rad/s\n",
                static_cast<unsigned long long>(seed), mean_speed, min_step, max_accel, max_rate);
  }
}

TEST(renderTrajectory, DeterministicScalesWithSpeedAndValidates) {
  const Scene scene = GenerateScene(SceneOptions{}, 7).value();
  TrajectoryOptions options;
  options.num_frames = 60;
  const std::vector<SE3> a = GenerateTrajectory(scene, options, 7).value();
  const std::vector<SE3> b = GenerateTrajectory(scene, options, 7).value();
  const std::vector<SE3> c = GenerateTrajectory(scene, options, 8).value();
  for (size_t i = 0; i < a.size(); ++i) EXPECT_EQ(a[i].matrix(), b[i].matrix());
  EXPECT_NE(a[10].matrix(), c[10].matrix());
  options.speed_scale = 0.5;
  const std::vector<SE3> slow = GenerateTrajectory(scene, options, 7).value();
  auto length = [](const std::vector<SE3>& p) {
    double s = 0;
    for (size_t i = 1; i < p.size(); ++i) s += (p[i].translation() - p[i - 1].translation()).norm();
    return s;
  };
  EXPECT_NEAR(length(slow) / length(a), 0.5, 0.15);

  TrajectoryOptions bad;
  bad.fps = 0;
  EXPECT_NE(bad.Validate().message().find("fps"), std::string::npos);
  bad = TrajectoryOptions{};
  bad.num_frames = 0;
  EXPECT_NE(bad.Validate().message().find("num_frames"), std::string::npos);
  EXPECT_FALSE(GenerateTrajectory(scene, bad, 1).ok());

  const Trajectory stamped = ToStamped(a, 30.0);
  EXPECT_DOUBLE_EQ(stamped[3].timestamp, 0.1);
}

}  // namespace
}  // namespace tandem::render
