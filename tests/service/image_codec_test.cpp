// The wire's 16-bit depth PNG (EncodePng16 / DecodePng16, DepthToU16) codes
// depth exactly and stays a standard PNG that another libpng reader (common's
// ReadPng16, from a file) reads the same.
#include "tandem/service/image_codec.h"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <fstream>
#include <random>

#include <gtest/gtest.h>

#include "tandem/common/io.h"
#include "test_utils.h"

namespace tandem::service {
namespace {

bool SameImage(const ImageU16& a, const ImageU16& b) {
  return a.width() == b.width() && a.height() == b.height() &&
         std::memcmp(a.data(), b.data(), a.size() * sizeof(uint16_t)) == 0;
}

// Ray-cast-like depth: smooth slanted planes and a sphere, holes (0) and
// every 16-bit extreme.
ImageU16 DepthLike(int w, int h) {
  DepthMap depth(w, h, 0.0f);
  std::mt19937 rng(5);
  std::uniform_real_distribution<float> jitter(-0.002f, 0.002f);
  for (int y = 0; y < h; ++y) {
    for (int x = 0; x < w; ++x) {
      float d = 2.0f + 0.004f * float(x) + 0.002f * float(y);
      const float dx = float(x - w / 2), dy = float(y - h / 2), r = 0.25f * float(std::min(w, h));
      if (dx * dx + dy * dy < r * r) d = 1.5f - 0.5f * std::sqrt(1.0f - (dx * dx + dy * dy) / (r * r));
      if ((x / 16 + y / 12) % 7 == 3) d = 0.0f;  // holes
      if (y > h - 5) d += jitter(rng);
      depth(x, y) = d;
    }
  }
  ImageU16 out = DepthToU16(depth, 5000.0);
  out(0, 0) = 65535;
  out(1, 0) = 1;
  out(2, 0) = 0;
  out(3, 0) = 0x00ff;
  out(4, 0) = 0xff00;
  return out;
}

TEST(ImageCodecTest, Depth16RoundTripsExactly) {
  for (const auto& [w, h] : {std::pair{640, 480}, std::pair{161, 121}, std::pair{7, 1}, std::pair{1, 9}}) {
    const ImageU16 img = w >= 8 ? DepthLike(w, h) : ImageU16(w, h, 0);
    ImageU16 noise(w, h);
    std::mt19937 rng(uint32_t(w * 1000 + h));
    for (size_t i = 0; i < noise.size(); ++i) noise.data()[i] = uint16_t(rng());
    for (const ImageU16* src : {&img, static_cast<const ImageU16*>(&noise)}) {
      auto png = EncodePng16(*src);
      ASSERT_TRUE(png.ok()) << png.status().ToString();
      auto back = DecodePng16(*png);
      ASSERT_TRUE(back.ok()) << back.status().ToString();
      EXPECT_TRUE(SameImage(*src, *back)) << w << "x" << h;
    }
  }
}

TEST(ImageCodecTest, Depth16IsAStandardPngOtherReadersRead) {
  const ImageU16 img = DepthLike(640, 480);
  auto png = EncodePng16(img);
  ASSERT_TRUE(png.ok()) << png.status().ToString();
  ASSERT_GT(png->size(), 33u);
  EXPECT_EQ(png->substr(0, 8), std::string("\x89PNG\r\n\x1a\n", 8));
  EXPECT_EQ(png->substr(12, 4), "IHDR");
  EXPECT_EQ(uint8_t((*png)[24]), 16);  // bit depth
  EXPECT_EQ(uint8_t((*png)[25]), 0);   // colour type: grey
  const std::string path = testing::MakeTempDir("image_codec_test") + "/depth.png";
  {
    std::ofstream f(path, std::ios::binary);
    f.write(png->data(), std::streamsize(png->size()));
  }
  auto read = ReadPng16(path);
  ASSERT_TRUE(read.ok()) << read.status().ToString();
  EXPECT_TRUE(SameImage(img, *read));
  // And the other way: a file common's WritePng wrote decodes the same.
  const std::string path2 = path + ".2.png";
  ASSERT_TRUE(WritePng(path2, img).ok());
  std::ifstream in(path2, std::ios::binary);
  const std::string bytes((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  auto decoded = DecodePng16(bytes);
  ASSERT_TRUE(decoded.ok()) << decoded.status().ToString();
  EXPECT_TRUE(SameImage(img, *decoded));
}

TEST(ImageCodecTest, DepthToU16AndBackKeepsTheScaleStepAndHoles) {
  DepthMap depth(4, 1, 0.0f);
  depth(0, 0) = 1.23456f;
  depth(1, 0) = 0.0f;
  depth(2, 0) = 20.0f;  // does not fit 16 bits at 5000/m -> no depth
  depth(3, 0) = std::nanf("");
  auto png = EncodePng16(DepthToU16(depth, 5000.0));
  ASSERT_TRUE(png.ok());
  auto back = DecodePng16(*png);
  ASSERT_TRUE(back.ok());
  const DepthMap d = U16ToDepth(*back, 5000.0);
  EXPECT_NEAR(d(0, 0), 1.23456f, 0.5 / 5000.0 + 1e-6);
  EXPECT_EQ(d(1, 0), 0.0f);
  EXPECT_EQ(d(2, 0), 0.0f);
  EXPECT_EQ(d(3, 0), 0.0f);
}

}  // namespace
}  // namespace tandem::service
