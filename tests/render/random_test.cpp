#include "tandem/render/random.h"

#include <cmath>

#include <gtest/gtest.h>

namespace tandem::render {
namespace {

TEST(renderRandom, SameSeedSameSequenceAndKnownFirstValue) {
  Rng a(42), b(42), c(43);
  bool differs = false;
  for (int i = 0; i < 100; ++i) {
    const uint64_t va = a.Next();
    EXPECT_EQ(va, b.Next());
    differs |= va != c.Next();
  }
  EXPECT_TRUE(differs);
  // splitmix64 reference value for state 0 (published test vector).
  uint64_t state = 0;
  EXPECT_EQ(SplitMix64(&state), 0xE220A8397B1DCDAFull);
}

TEST(renderRandom, UniformAndNormalMoments) {
  Rng rng(7);
  const int n = 200000;
  double sum = 0, sum_sq = 0, nsum = 0, nsum_sq = 0;
  for (int i = 0; i < n; ++i) {
    const double u = rng.Uniform();
    ASSERT_GE(u, 0.0);
    ASSERT_LT(u, 1.0);
    sum += u;
    sum_sq += u * u;
    const double z = rng.Normal();
    nsum += z;
    nsum_sq += z * z;
  }
  EXPECT_NEAR(sum / n, 0.5, 0.005);
  EXPECT_NEAR(sum_sq / n - 0.25, 1.0 / 12.0, 0.002);
  EXPECT_NEAR(nsum / n, 0.0, 0.01);
  EXPECT_NEAR(nsum_sq / n, 1.0, 0.02);
  for (int i = 0; i < 1000; ++i) {
    const int k = rng.UniformInt(-3, 5);
    ASSERT_GE(k, -3);
    ASSERT_LE(k, 5);
  }
}

TEST(renderRandom, MixSeedSeparatesStreams) {
  EXPECT_NE(MixSeed(1, 1), MixSeed(1, 2));
  EXPECT_NE(MixSeed(1, 1), MixSeed(2, 1));
  EXPECT_EQ(MixSeed(5, 9), MixSeed(5, 9));
}

}  // namespace
}  // namespace tandem::render
