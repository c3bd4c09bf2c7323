#include <cmath>
#include <limits>

#include <gtest/gtest.h>

#include "tandem/mvs/depth_range.h"

namespace tandem::mvs {
namespace {

TEST(DepthRangeTest, FollowsTheRuleOfTheSupplementary) {
  DepthRangeRule rule;
  auto mean = DepthRangeRule::MeanDepth({1.0f, 2.0f, 3.0f, 0.0f, std::nanf("")});
  ASSERT_TRUE(mean.ok());
  EXPECT_DOUBLE_EQ(*mean, 2.0);
  auto first = rule.Next(*mean);
  ASSERT_TRUE(first.ok());
  EXPECT_DOUBLE_EQ(first->min_m, 0.01);
  EXPECT_DOUBLE_EQ(first->max_m, 20.0);  // 10 x the mean sparse depth
  EXPECT_FALSE(rule.has_prediction());

  DepthMap predicted(4, 2, 0.0f);
  predicted(1, 0) = 3.0f;
  predicted(2, 1) = 4.0f;
  predicted(3, 1) = std::numeric_limits<float>::infinity();  // ignored
  EXPECT_TRUE(rule.Observe(predicted));
  auto second = rule.Next(/*unused*/ 100.0);
  ASSERT_TRUE(second.ok());
  EXPECT_DOUBLE_EQ(second->max_m, 6.0);  // 1.5 x the previous maximum
  // An empty prediction keeps the last maximum.
  EXPECT_FALSE(rule.Observe(DepthMap(4, 2, 0.0f)));
  EXPECT_DOUBLE_EQ(rule.Next(1.0)->max_m, 6.0);
  rule.Reset();
  EXPECT_DOUBLE_EQ(rule.Next(1.0)->max_m, 10.0);
}

TEST(DepthRangeTest, ErrorsSayWhy) {
  DepthRangeRule rule;
  EXPECT_EQ(rule.Next(0.0).status().code(), StatusCode::kInvalidArgument);
  EXPECT_EQ(rule.Next(std::nan("")).status().code(), StatusCode::kInvalidArgument);
  EXPECT_EQ(DepthRangeRule::MeanDepth({0.0f, -1.0f}).status().code(), StatusCode::kInvalidArgument);
  DepthRangeOptions o;
  o.follow_factor = 1.0;
  EXPECT_NE(o.Validate().message().find("follow_factor"), std::string::npos);
  o = {};
  o.depth_min_m = 0.0;
  EXPECT_NE(o.Validate().message().find("depth_min_m"), std::string::npos);
  EXPECT_NE(DepthRangeRule(o).Next(1.0).status().message().find("depth_min_m"), std::string::npos);
}

}  // namespace
}  // namespace tandem::mvs
