#include "tandem/eval/depth_metrics.h"

#include <cmath>
#include <limits>

#include <gtest/gtest.h>

namespace tandem::eval {
namespace {

DepthMap Ramp(int w, int h) {
  DepthMap d(w, h);
  for (int y = 0; y < h; ++y) {
    for (int x = 0; x < w; ++x) d(x, y) = 1.0f + 0.05f * float(x) + 0.1f * float(y);
  }
  return d;
}

TEST(ComputeDepthMetrics, IdenticalMapsArePerfect) {
  const DepthMap gt = Ramp(16, 12);
  auto m = ComputeDepthMetrics(gt, gt);
  ASSERT_TRUE(m.ok());
  EXPECT_EQ(m->num_valid, 16u * 12u);
  EXPECT_EQ(m->abs_m, 0.0);
  EXPECT_EQ(m->a1, 1.0);
  EXPECT_EQ(m->a3, 1.0);
  EXPECT_EQ(m->d1, 1.0);
}

TEST(ComputeDepthMetrics, KnownErrors) {
  // gt 2 m everywhere; half the pixels 5 % too far (10 cm), half exact.
  DepthMap gt(10, 10, 2.0f), pred(10, 10, 2.0f);
  for (int y = 0; y < 5; ++y) {
    for (int x = 0; x < 10; ++x) pred(x, y) = 2.1f;
  }
  auto m = ComputeDepthMetrics(gt, pred);
  ASSERT_TRUE(m.ok());
  EXPECT_NEAR(m->abs_cm(), 5.0, 1e-4);
  EXPECT_NEAR(m->abs_rel, 0.025, 1e-6);
  EXPECT_NEAR(m->rmse_m, std::sqrt(0.5 * 0.01), 1e-6);
  EXPECT_DOUBLE_EQ(m->a1, 1.0);  // 5 % < 10 %
  EXPECT_DOUBLE_EQ(m->a2, 0.5);  // 5 % >= 1 %
  EXPECT_DOUBLE_EQ(m->a3, 0.5);
  EXPECT_DOUBLE_EQ(m->d1, 1.0);

  // A 30 % error fails a1 and d1 (1.3 > 1.25); 0.5 % passes a2 but not a3.
  pred(0, 9) = 2.6f;
  pred(1, 9) = 2.01f;
  auto m2 = ComputeDepthMetrics(gt, pred);
  ASSERT_TRUE(m2.ok());
  EXPECT_DOUBLE_EQ(m2->a1, 0.99);
  EXPECT_DOUBLE_EQ(m2->d1, 0.99);
  EXPECT_DOUBLE_EQ(m2->a2, 0.49);
  EXPECT_DOUBLE_EQ(m2->a3, 0.48);
}

TEST(ComputeDepthMetrics, OnlyPixelsValidInBothCount) {
  DepthMap gt(4, 1, 1.0f), pred(4, 1, 1.0f);
  gt(0, 0) = 0.0f;                                        // no ground truth
  gt(1, 0) = std::numeric_limits<float>::quiet_NaN();     // non-finite ground truth
  pred(2, 0) = -1.0f;                                     // invalid prediction
  pred(3, 0) = 1.5f;
  auto m = ComputeDepthMetrics(gt, pred);
  ASSERT_TRUE(m.ok());
  EXPECT_EQ(m->num_valid, 1u);
  EXPECT_NEAR(m->abs_m, 0.5, 1e-6);

  DepthEvalOptions range;
  range.max_depth_m = 0.5;  // excludes everything
  EXPECT_FALSE(ComputeDepthMetrics(gt, pred, range).ok());
}

TEST(ComputeDepthMetrics, MedianScalingRecoversAScaledPrediction) {
  const DepthMap gt = Ramp(20, 10);
  DepthMap pred = gt;
  for (float& d : pred.pixels()) d *= 0.4f;  // monocular: right shape, wrong scale
  auto raw = ComputeDepthMetrics(gt, pred);
  ASSERT_TRUE(raw.ok());
  EXPECT_NEAR(raw->abs_rel, 0.6, 1e-5);
  EXPECT_EQ(raw->d1, 0.0);

  DepthEvalOptions median;
  median.scaling = DepthScaling::kMedian;
  auto m = ComputeDepthMetrics(gt, pred, median);
  ASSERT_TRUE(m.ok());
  EXPECT_NEAR(m->scale, 2.5, 1e-5);
  EXPECT_NEAR(m->abs_rel, 0.0, 1e-6);
  EXPECT_EQ(m->a3, 1.0);

  DepthEvalOptions given;
  given.scaling = DepthScaling::kGiven;
  given.scale = 2.5;
  auto g = ComputeDepthMetrics(gt, pred, given);
  ASSERT_TRUE(g.ok());
  EXPECT_EQ(g->scale, 2.5);
  EXPECT_NEAR(g->abs_m, 0.0, 1e-5);
  given.scale = -1.0;
  EXPECT_FALSE(ComputeDepthMetrics(gt, pred, given).ok());
}

TEST(ComputeDepthMetrics, FailsOnSizeMismatchOrNoOverlap) {
  auto a = ComputeDepthMetrics(DepthMap(4, 4, 1.0f), DepthMap(4, 5, 1.0f));
  ASSERT_FALSE(a.ok());
  EXPECT_NE(a.status().message().find("4x4"), std::string::npos);
  EXPECT_FALSE(ComputeDepthMetrics(DepthMap(4, 4, 1.0f), DepthMap(4, 4, 0.0f)).ok());
}

TEST(DepthMetricsAccumulator, MeanOverImagesAndPooled) {
  DepthMetrics a, b;
  a.num_valid = 100;
  a.abs_m = 0.1;
  a.a1 = 1.0;
  a.rmse_m = 0.1;
  b.num_valid = 300;
  b.abs_m = 0.5;
  b.a1 = 0.0;
  b.rmse_m = 0.5;
  DepthMetricsAccumulator acc;
  acc.Add(a);
  acc.Add(b);
  const DepthMetrics mean = acc.MeanOverImages();
  EXPECT_EQ(mean.num_valid, 400u);
  EXPECT_DOUBLE_EQ(mean.abs_m, 0.3);
  EXPECT_DOUBLE_EQ(mean.a1, 0.5);
  const DepthMetrics pooled = acc.PooledOverPixels();
  EXPECT_DOUBLE_EQ(pooled.abs_m, 0.4);
  EXPECT_DOUBLE_EQ(pooled.a1, 0.25);
  EXPECT_NEAR(pooled.rmse_m, std::sqrt((100 * 0.01 + 300 * 0.25) / 400.0), 1e-12);
}

}  // namespace
}  // namespace tandem::eval
