#include "tandem/common/alignment.h"

#include <cmath>
#include <random>

#include <gtest/gtest.h>

namespace tandem {
namespace {

std::vector<Vec3> RandomPoints(int n, unsigned seed) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<double> u(-2.0, 2.0);
  std::vector<Vec3> pts;
  for (int i = 0; i < n; ++i) pts.emplace_back(u(rng), u(rng), u(rng));
  return pts;
}

std::vector<Vec3> Apply(const Sim3& T, const std::vector<Vec3>& pts) {
  std::vector<Vec3> out;
  for (const Vec3& p : pts) out.push_back(T * p);
  return out;
}

void ExpectSim3Near(const Sim3& a, const Sim3& b, double tol) {
  EXPECT_NEAR(a.scale(), b.scale(), tol);
  EXPECT_LT((a.rotation() - b.rotation()).cwiseAbs().maxCoeff(), tol);
  EXPECT_LT((a.translation() - b.translation()).cwiseAbs().maxCoeff(), tol);
}

TEST(UmeyamaAlignment, RecoversKnownSim3) {
  const Sim3 T_dst_src(2.5, ExpSO3(Vec3(0.3, -1.2, 2.0)), Vec3(1.0, -4.0, 0.5));
  const std::vector<Vec3> src = RandomPoints(50, 1);
  auto est = UmeyamaAlignment(src, Apply(T_dst_src, src), /*with_scale=*/true);
  ASSERT_TRUE(est.ok()) << est.status().ToString();
  ExpectSim3Near(*est, T_dst_src, 1e-9);
}

TEST(UmeyamaAlignment, RecoversKnownSE3WithScaleFixed) {
  const Sim3 T_dst_src(1.0, ExpSO3(Vec3(-2.0, 0.4, 0.1)), Vec3(-3.0, 2.0, 7.0));
  const std::vector<Vec3> src = RandomPoints(20, 2);
  auto est = UmeyamaAlignment(src, Apply(T_dst_src, src), /*with_scale=*/false);
  ASSERT_TRUE(est.ok()) << est.status().ToString();
  ExpectSim3Near(*est, T_dst_src, 1e-9);
  EXPECT_EQ(est->scale(), 1.0);
}

TEST(UmeyamaAlignment, RigidFitOfScaledPointsKeepsScaleOne) {
  // The best rigid fit of a scaled copy still finds the rotation.
  const Sim3 T(3.0, ExpSO3(Vec3(0.0, 0.0, 1.0)), Vec3::Zero());
  const std::vector<Vec3> src = RandomPoints(30, 3);
  auto est = UmeyamaAlignment(src, Apply(T, src), false);
  ASSERT_TRUE(est.ok());
  EXPECT_EQ(est->scale(), 1.0);
  EXPECT_LT((est->rotation() - T.rotation()).cwiseAbs().maxCoeff(), 1e-9);
}

TEST(UmeyamaAlignment, ThreeCoplanarPointsSuffice) {
  const Sim3 T(0.5, ExpSO3(Vec3(1.0, 2.0, 0.5)), Vec3(1, 2, 3));
  const std::vector<Vec3> src = {Vec3(0, 0, 0), Vec3(1, 0, 0), Vec3(0, 2, 0)};
  auto est = UmeyamaAlignment(src, Apply(T, src), true);
  ASSERT_TRUE(est.ok()) << est.status().ToString();
  ExpectSim3Near(*est, T, 1e-9);
}

TEST(UmeyamaAlignment, FailsOnTooFewPoints) {
  const std::vector<Vec3> two = {Vec3(0, 0, 0), Vec3(1, 0, 0)};
  auto est = UmeyamaAlignment(two, two, true);
  ASSERT_FALSE(est.ok());
  EXPECT_EQ(est.status().code(), StatusCode::kInvalidArgument);
  EXPECT_NE(est.status().message().find("at least 3"), std::string::npos);
}

TEST(UmeyamaAlignment, FailsOnCollinearOrCoincidentPoints) {
  const std::vector<Vec3> line = {Vec3(0, 0, 0), Vec3(1, 1, 1), Vec3(2, 2, 2), Vec3(-3, -3, -3)};
  auto est = UmeyamaAlignment(line, line, true);
  ASSERT_FALSE(est.ok());
  EXPECT_NE(est.status().message().find("degenerate"), std::string::npos);
  const std::vector<Vec3> same(5, Vec3(1, 2, 3));
  EXPECT_FALSE(UmeyamaAlignment(same, same, false).ok());
}

TEST(UmeyamaAlignment, FailsOnSizeMismatchAndNonFinite) {
  const std::vector<Vec3> a = RandomPoints(4, 4);
  std::vector<Vec3> b = RandomPoints(5, 5);
  EXPECT_FALSE(UmeyamaAlignment(a, b, true).ok());
  b.resize(4);
  b[2].x() = std::nan("");
  EXPECT_FALSE(UmeyamaAlignment(a, b, true).ok());
}

}  // namespace
}  // namespace tandem
