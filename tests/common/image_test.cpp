#include "tandem/common/image.h"

#include <gtest/gtest.h>

namespace tandem {
namespace {

TEST(ImageTest, DownsampleAveragesBlocks) {
  ImageF img(4, 2);
  for (int x = 0; x < 4; ++x) {
    img(x, 0) = float(x);
    img(x, 1) = float(x + 4);
  }
  const ImageF half = Downsample2x(img);
  ASSERT_EQ(half.width(), 2);
  ASSERT_EQ(half.height(), 1);
  EXPECT_FLOAT_EQ(half(0, 0), (0 + 1 + 4 + 5) / 4.0f);
  EXPECT_FLOAT_EQ(half(1, 0), (2 + 3 + 6 + 7) / 4.0f);
}

TEST(ImageTest, DepthDownsampleNeverMixesInvalid) {
  DepthMap d(2, 2, 0.0f);
  d(0, 0) = 2.0f;
  d(1, 1) = 4.0f;
  EXPECT_FLOAT_EQ(DownsampleDepth2x(d)(0, 0), 3.0f);
  DepthMap empty(2, 2, 0.0f);
  EXPECT_FLOAT_EQ(DownsampleDepth2x(empty)(0, 0), 0.0f);
  DepthMap nan(2, 2, std::nanf(""));
  EXPECT_EQ(CountValid(DownsampleDepth2x(nan)), 0u);
}

TEST(ImageTest, PyramidSizesAndBilinear) {
  ImageF img(65, 33, 1.0f);
  const auto pyr = BuildPyramid(img, 4);
  ASSERT_EQ(pyr.size(), 4u);
  EXPECT_EQ(pyr[3].width(), 8);
  EXPECT_EQ(pyr[3].height(), 4);
  ImageF ramp(3, 3);
  for (int y = 0; y < 3; ++y)
    for (int x = 0; x < 3; ++x) ramp(x, y) = float(2 * x + 10 * y);
  EXPECT_FLOAT_EQ(SampleBilinear(ramp, 0.5f, 0.25f), 1.0f + 2.5f);
  EXPECT_FLOAT_EQ(SampleBilinear(ramp, 2.0f, 2.0f), 24.0f);
}

TEST(ImageTest, GrayConversionAndGradients) {
  ImageRgb rgb(3, 3, Rgb8{255, 255, 255});
  EXPECT_NEAR(ToGray(rgb)(1, 1), 255.0f, 1e-3);
  ImageF ramp(5, 5);
  for (int y = 0; y < 5; ++y)
    for (int x = 0; x < 5; ++x) ramp(x, y) = float(3 * x - y);
  ImageF gx, gy;
  Gradients(ramp, &gx, &gy);
  EXPECT_FLOAT_EQ(gx(2, 2), 3.0f);
  EXPECT_FLOAT_EQ(gy(2, 2), -1.0f);
  EXPECT_EQ(ToU8(ramp)(0, 4), 0);  // clamped
}

}  // namespace
}  // namespace tandem
