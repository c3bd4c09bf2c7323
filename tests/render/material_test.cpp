#include "tandem/render/material.h"

#include <cmath>
#include <vector>

#include <gtest/gtest.h>

namespace tandem::render {
namespace {

// Standard deviation of the albedo's green channel over a 1 m x 1 m patch of
// the plane z = 0.3 (local frame).
double PatchStdDev(const Material& m) {
  double sum = 0, sum_sq = 0;
  int n = 0;
  for (int i = 0; i < 100; ++i) {
    for (int j = 0; j < 100; ++j) {
      const float g = EvaluateAlbedo(m, Eigen::Vector3f(0.01f * i, 0.01f * j, 0.3f), Eigen::Vector3f::UnitZ()).y();
      sum += g;
      sum_sq += g * g;
      ++n;
    }
  }
  return std::sqrt(std::max(0.0, sum_sq / n - (sum / n) * (sum / n)));
}

TEST(renderMaterial, NoiseIsBoundedSmoothAndSeeded) {
  float lo = 1, hi = -1;
  double max_step = 0;
  for (int i = 0; i < 2000; ++i) {
    const Eigen::Vector3f p(0.013f * i, 0.7f, -2.1f);
    const float v = ValueNoise(p, 3);
    lo = std::min(lo, v);
    hi = std::max(hi, v);
    max_step = std::max(max_step, double(std::abs(ValueNoise(p + Eigen::Vector3f(0.013f, 0, 0), 3) - v)));
  }
  EXPECT_GE(lo, -1.0f);
  EXPECT_LE(hi, 1.0f);
  EXPECT_GT(hi - lo, 0.8f);   // uses its range
  EXPECT_LT(max_step, 0.05);  // continuous (0.013 lattice units per step)
  EXPECT_NE(ValueNoise(Eigen::Vector3f(0.5f, 0.5f, 0.5f), 1), ValueNoise(Eigen::Vector3f(0.5f, 0.5f, 0.5f), 2));
  const float f = FractalNoise(Eigen::Vector3f(1.3f, 2.2f, 0.1f), 4, 9);
  EXPECT_GE(f, -1.0f);
  EXPECT_LE(f, 1.0f);
}

TEST(renderMaterial, PatternsAreTexturedExceptUniform) {
  Rng rng(11);
  int seen[5] = {0, 0, 0, 0, 0};
  for (int i = 0; i < 200; ++i) {
    const Material m = RandomMaterial(SurfaceKind::kObject, &rng);
    ++seen[int(m.pattern)];
    const double sd = PatchStdDev(m);
    if (m.pattern == Pattern::kUniform) {
      EXPECT_LT(sd, 0.02) << PatternName(m.pattern);
    } else if (m.pattern != Pattern::kBlotches) {
      // Blotches may fall on one side of the threshold over a small patch.
      const double contrast = (m.color_a - m.color_b).norm() + m.detail_amplitude;
      if (contrast > 0.3) {
        EXPECT_GT(sd, 0.004) << PatternName(m.pattern);
      }
    }
  }
  for (int k = 0; k < 5; ++k) EXPECT_GT(seen[k], 0) << "pattern " << PatternName(Pattern(k)) << " never drawn";
}

TEST(renderMaterial, AlbedoInRangeAndDeterministic) {
  Rng a(5), b(5);
  for (int i = 0; i < 50; ++i) {
    const Material ma = RandomMaterial(SurfaceKind::kWall, &a);
    const Material mb = RandomMaterial(SurfaceKind::kWall, &b);
    for (int k = 0; k < 50; ++k) {
      const Eigen::Vector3f p(0.37f * k, -0.11f * k, 0.05f * k);
      const Eigen::Vector3f n = Eigen::Vector3f(1.0f, 0.3f * (k % 3), -0.2f).normalized();
      const Eigen::Vector3f va = EvaluateAlbedo(ma, p, n);
      EXPECT_EQ(va, EvaluateAlbedo(mb, p, n));
      EXPECT_GE(va.minCoeff(), 0.0f);
      EXPECT_LE(va.maxCoeff(), 1.0f);
    }
  }
}

}  // namespace
}  // namespace tandem::render
