#include <cmath>

#include <gtest/gtest.h>

#include "tandem/mvs/mvs_options.h"

namespace tandem::mvs {
namespace {

TEST(MvsOptionsTest, DefaultsAreTheAuthorsModel) {
  const MvsOptions o;
  EXPECT_TRUE(o.Validate().ok());
  EXPECT_EQ(o.planes_per_stage, (std::array<int, 3>{48, 4, 4}));
  EXPECT_EQ(o.interval_ratios, (std::array<double, 3>{1.0, 0.5, 0.25}));
  EXPECT_EQ(o.num_views, 7);
  EXPECT_TRUE(o.view_aggregation);
}

TEST(MvsOptionsTest, AcceptsFourOrMultiplesOfEightPlanes) {
  MvsOptions o;
  o.planes_per_stage = {32, 8, 4};
  EXPECT_TRUE(o.Validate().ok());
  o.planes_per_stage = {4, 16, 24};
  EXPECT_TRUE(o.Validate().ok());
}

TEST(MvsOptionsTest, ErrorsNameTheField) {
  auto message = [](MvsOptions o) {
    const Status s = o.Validate();
    EXPECT_EQ(s.code(), StatusCode::kInvalidArgument);
    return s.message();
  };
  MvsOptions o;
  o.planes_per_stage[1] = 6;
  EXPECT_NE(message(o).find("planes_per_stage[1]"), std::string::npos);
  o = {};
  o.planes_per_stage[0] = 0;
  EXPECT_NE(message(o).find("planes_per_stage[0]"), std::string::npos);
  o = {};
  o.interval_ratios[0] = 0.5;
  EXPECT_NE(message(o).find("interval_ratios[0]"), std::string::npos);
  o = {};
  o.interval_ratios[2] = -1;
  EXPECT_NE(message(o).find("interval_ratios[2]"), std::string::npos);
  o = {};
  o.interval_ratios[1] = std::nan("");
  EXPECT_NE(message(o).find("interval_ratios[1]"), std::string::npos);
  o = {};
  o.num_views = 1;
  EXPECT_NE(message(o).find("num_views"), std::string::npos);
  o = {};
  o.discard_percentage = 100;
  EXPECT_NE(message(o).find("discard_percentage"), std::string::npos);
  o = {};
  o.device = "";
  EXPECT_NE(message(o).find("device"), std::string::npos);
}

}  // namespace
}  // namespace tandem::mvs
