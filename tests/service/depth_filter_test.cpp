// DepthConsistencyFilter: which pixels of a new depth prediction survive the
// multi-view consistency check against earlier predictions.
#include "tandem/service/depth_filter.h"

#include <gtest/gtest.h>

namespace tandem::service {
namespace {

PinholeCamera Camera() {
  PinholeCamera K;
  K.fx = K.fy = 50;
  K.cx = 31.5;
  K.cy = 23.5;
  K.width = 64;
  K.height = 48;
  return K;
}

// A camera looking along +z at `x` metres along the world's x axis.
SE3 PoseAt(double x) { return SE3(Eigen::Quaterniond::Identity(), Vec3(x, 0, 0)); }

// Depth of the fronto-parallel wall z = `z` (world) seen from any PoseAt.
DepthMap Wall(const PinholeCamera& K, float z) { return DepthMap(K.width, K.height, z); }

size_t ValidPixels(const DepthMap& d) {
  size_t n = 0;
  for (float v : d.pixels()) n += IsValidDepth(v) ? 1 : 0;
  return n;
}

TEST(MappingDepthFilterTest, KeepsAgreeingPixelsAndDropsOutliers) {
  const PinholeCamera K = Camera();
  DepthConsistencyFilter filter({/*num_views=*/2, /*min_consistent_views=*/1, /*max_relative_difference=*/0.02});
  filter.Remember(1, Wall(K, 2.0f), K, PoseAt(0.0));

  // The next reference, 12 cm to the side, sees the same wall, with a
  // floater 30 % too far, one 20 % too near and one 1.5 % off (inside 2 %).
  DepthMap d = Wall(K, 2.0f);
  d(20, 20) = 2.6f;
  d(21, 20) = 1.6f;
  d(22, 20) = 2.03f;
  const DepthFilterStats s = filter.Apply(2, &d, K, PoseAt(0.12));
  EXPECT_EQ(s.views_checked, 1u);
  EXPECT_EQ(s.input_pixels, size_t(K.width * K.height));
  EXPECT_EQ(d(20, 20), 0.0f);
  EXPECT_EQ(d(21, 20), 0.0f);
  EXPECT_EQ(d(22, 20), 2.03f);
  EXPECT_EQ(d(30, 24), 2.0f);
  // The 3 columns the first view never saw (0.12 m at 2 m = 3 px to its
  // right) cannot be confirmed; everything else is.
  const size_t unseen = 3 * size_t(K.height);
  for (int y = 0; y < K.height; ++y) EXPECT_EQ(d(K.width - 1, y), 0.0f);
  EXPECT_EQ(s.kept_pixels, ValidPixels(d));
  EXPECT_EQ(s.kept_pixels, s.input_pixels - 2 - unseen);
}

TEST(MappingDepthFilterTest, TolerancesAndViewCountsAreRespected) {
  const PinholeCamera K = Camera();
  {  // 1.5 % off: kept at 2 %, dropped at 1 %.
    DepthConsistencyFilter loose({1, 1, 0.02}), tight({1, 1, 0.01});
    loose.Remember(1, Wall(K, 2.0f), K, PoseAt(0));
    tight.Remember(1, Wall(K, 2.0f), K, PoseAt(0));
    DepthMap a = Wall(K, 2.03f), b = Wall(K, 2.03f);
    EXPECT_EQ(loose.Apply(2, &a, K, PoseAt(0)).kept_pixels, a.size());
    EXPECT_EQ(tight.Apply(2, &b, K, PoseAt(0)).kept_pixels, 0u);
  }
  {  // Two views needed: one agreeing and one disagreeing earlier view is not enough.
    DepthConsistencyFilter f({2, 2, 0.02});
    f.Remember(1, Wall(K, 2.0f), K, PoseAt(0));
    f.Remember(2, Wall(K, 2.5f), K, PoseAt(0));
    DepthMap d = Wall(K, 2.0f);
    EXPECT_EQ(f.Apply(3, &d, K, PoseAt(0)).kept_pixels, 0u);
    f.Remember(3, Wall(K, 2.0f), K, PoseAt(0));  // replaces view 1 (num_views 2): views 2 and 3 now
    EXPECT_EQ(f.num_remembered(), 2u);
    DepthMap e = Wall(K, 2.0f);
    EXPECT_EQ(f.Apply(4, &e, K, PoseAt(0)).kept_pixels, 0u);  // only view 3 agrees
  }
}

TEST(MappingDepthFilterTest, FirstPredictionKeepsNothingAndIsNotItsOwnWitness) {
  const PinholeCamera K = Camera();
  DepthConsistencyFilter f({2, 1, 0.02});
  DepthMap d = Wall(K, 2.0f);
  const DepthFilterStats s = f.Apply(1, &d, K, PoseAt(0));
  EXPECT_EQ(s.views_checked, 0u);
  EXPECT_EQ(s.kept_pixels, 0u);
  EXPECT_EQ(ValidPixels(d), 0u);
  // A resent window of the same reference is not confirmed by its own earlier prediction.
  f.Remember(1, Wall(K, 2.0f), K, PoseAt(0));
  DepthMap again = Wall(K, 2.0f);
  EXPECT_EQ(f.Apply(1, &again, K, PoseAt(0)).views_checked, 0u);
  EXPECT_EQ(f.num_remembered(), 1u);
}

TEST(MappingDepthFilterTest, UsesTheLatestPoseOfRememberedKeyframes) {
  const PinholeCamera K = Camera();
  DepthConsistencyFilter f({1, 1, 0.02});
  // Remembered at a pose that BA later moves 0.2 m back along z.
  f.Remember(1, Wall(K, 2.2f), K, PoseAt(0));
  DepthMap stale = Wall(K, 2.0f);
  EXPECT_EQ(f.Apply(2, &stale, K, PoseAt(0)).kept_pixels, 0u);
  DepthMap refined = Wall(K, 2.0f);
  const auto latest = [](uint64_t id) -> std::optional<SE3> {
    if (id == 1) return SE3(Eigen::Quaterniond::Identity(), Vec3(0, 0, -0.2));
    return std::nullopt;
  };
  EXPECT_EQ(f.Apply(2, &refined, K, PoseAt(0), latest).kept_pixels, refined.size());
}

TEST(MappingDepthFilterTest, DisabledKeepsEverythingAndOptionsNameTheirField) {
  const PinholeCamera K = Camera();
  DepthConsistencyFilter off({0, 1, 0.02});
  EXPECT_FALSE(off.enabled());
  DepthMap d = Wall(K, 2.0f);
  d(3, 3) = 0.0f;
  const DepthFilterStats s = off.Apply(1, &d, K, PoseAt(0));
  EXPECT_EQ(s.kept_pixels, d.size() - 1);
  EXPECT_EQ(ValidPixels(d), d.size() - 1);

  EXPECT_TRUE(DepthConsistencyOptions{}.Validate().ok());
  Status bad = DepthConsistencyOptions{2, 3, 0.02}.Validate();
  EXPECT_NE(bad.message().find("consistency_min_views"), std::string::npos) << bad.message();
  bad = DepthConsistencyOptions{2, 1, 0.0}.Validate();
  EXPECT_NE(bad.message().find("consistency_max_rel_diff"), std::string::npos) << bad.message();
  bad = DepthConsistencyOptions{-1, 1, 0.02}.Validate();
  EXPECT_NE(bad.message().find("consistency_views"), std::string::npos) << bad.message();
}

}  // namespace
}  // namespace tandem::service
