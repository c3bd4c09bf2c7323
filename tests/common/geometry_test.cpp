#include "tandem/common/geometry.h"

#include <random>

#include <gtest/gtest.h>

namespace tandem {
namespace {

Vec6 RandomTwist(std::mt19937& rng, double scale) {
  std::normal_distribution<double> n(0.0, scale);
  Vec6 xi;
  for (int i = 0; i < 6; ++i) xi(i) = n(rng);
  return xi;
}

TEST(GeometryTest, Se3ExpLogRoundTrip) {
  std::mt19937 rng(1);
  for (int i = 0; i < 200; ++i) {
    const Vec6 xi = RandomTwist(rng, i < 100 ? 1.0 : 1e-6);
    const Vec6 back = SE3::Exp(xi).Log();
    EXPECT_LT((back - xi).norm(), 1e-9 * std::max(1.0, xi.norm())) << xi.transpose();
  }
}

TEST(GeometryTest, Se3ExpMatchesMatrixExponential) {
  // exp of the 4x4 twist matrix, by a long Taylor series.
  const Vec6 xi = (Vec6() << 0.3, -0.2, 0.5, 0.4, -0.7, 0.2).finished();
  Mat4 X = Mat4::Zero();
  X.block<3, 3>(0, 0) = Hat(xi.tail<3>());
  X.block<3, 1>(0, 3) = xi.head<3>();
  Mat4 E = Mat4::Identity(), term = Mat4::Identity();
  for (int k = 1; k < 40; ++k) {
    term = term * X / k;
    E += term;
  }
  EXPECT_LT((SE3::Exp(xi).matrix() - E).norm(), 1e-12);
}

TEST(GeometryTest, Se3CompositionInverseAndAction) {
  std::mt19937 rng(2);
  const SE3 A = SE3::Exp(RandomTwist(rng, 1.0));
  const SE3 B = SE3::Exp(RandomTwist(rng, 1.0));
  const Vec3 p(0.3, -1.2, 2.0);
  EXPECT_LT(((A * B) * p - A * (B * p)).norm(), 1e-12);
  EXPECT_LT(((A * A.inverse()).matrix() - Mat4::Identity()).norm(), 1e-12);
  EXPECT_LT(((A * B).matrix() - A.matrix() * B.matrix()).norm(), 1e-12);
  EXPECT_LT((SE3(A.matrix()).matrix() - A.matrix()).norm(), 1e-12);
}

TEST(GeometryTest, LogSo3NearPi) {
  const Vec3 w = Vec3(1, 2, -1).normalized() * (M_PI - 1e-9);
  EXPECT_LT((LogSO3(ExpSO3(w)) - w).norm(), 1e-6);
  EXPECT_NEAR(LogSO3(ExpSO3(Vec3(0, 0, 3.0))).norm(), 3.0, 1e-12);
}

TEST(GeometryTest, InterpolateEndpointsAndMidpoint) {
  const SE3 a = SE3::Exp((Vec6() << 0, 0, 0, 0, 0, 0).finished());
  const SE3 b = SE3::Exp((Vec6() << 2, 0, 0, 0, 0, 1.0).finished());
  EXPECT_LT((Interpolate(a, b, 0.0).matrix() - a.matrix()).norm(), 1e-12);
  EXPECT_LT((Interpolate(a, b, 1.0).matrix() - b.matrix()).norm(), 1e-12);
  const SE3 mid = Interpolate(a, b, 0.5);
  EXPECT_NEAR(RotationAngle(mid), 0.5, 1e-12);
  EXPECT_LT((mid.translation() - 0.5 * b.translation()).norm(), 1e-12);
}

TEST(GeometryTest, Sim3ExpLogRoundTripAndAction) {
  std::mt19937 rng(3);
  std::normal_distribution<double> n(0.0, 0.5);
  for (int i = 0; i < 200; ++i) {
    Vec7 xi;
    const double s = i % 3 == 0 ? 1e-8 : 1.0;
    for (int k = 0; k < 7; ++k) xi(k) = n(rng) * s;
    if (i % 5 == 0) xi.segment<3>(3).setZero();  // pure scale + translation
    if (i % 7 == 0) xi(6) = 0;                   // no scale: must equal SE(3)
    const Sim3 S = Sim3::Exp(xi);
    EXPECT_LT((S.Log() - xi).norm(), 1e-8) << xi.transpose();
    if (xi(6) == 0) {
      EXPECT_LT((S.matrix() - SE3::Exp(xi.head<6>()).matrix()).norm(), 1e-9);
    }
  }
}

TEST(GeometryTest, Sim3ExpMatchesMatrixExponential) {
  const Vec7 xi = (Vec7() << 0.3, -0.2, 0.5, 0.4, -0.7, 0.2, 0.35).finished();
  Mat4 X = Mat4::Zero();
  X.block<3, 3>(0, 0) = Hat(xi.segment<3>(3)) + xi(6) * Mat3::Identity();
  X.block<3, 1>(0, 3) = xi.head<3>();
  Mat4 E = Mat4::Identity(), term = Mat4::Identity();
  for (int k = 1; k < 40; ++k) {
    term = term * X / k;
    E += term;
  }
  EXPECT_LT((Sim3::Exp(xi).matrix() - E).norm(), 1e-12);
}

TEST(GeometryTest, Sim3CompositionAndInverse) {
  const Sim3 A(2.0, ExpSO3(Vec3(0.1, 0.2, 0.3)), Vec3(1, 2, 3));
  const Sim3 B(0.5, ExpSO3(Vec3(-0.3, 0.0, 0.9)), Vec3(-1, 0, 4));
  EXPECT_LT(((A * B).matrix() - A.matrix() * B.matrix()).norm(), 1e-12);
  EXPECT_LT(((A * A.inverse()).matrix() - Mat4::Identity()).norm(), 1e-12);
  const SE3 T = SE3::Exp((Vec6() << 1, 0, 0, 0, 0.3, 0).finished());
  const SE3 TT = A.TransformPose(T);
  EXPECT_LT((TT.translation() - A * T.translation()).norm(), 1e-12);
  EXPECT_NEAR(TT.quaternion().angularDistance(A.quaternion() * T.quaternion()), 0.0, 1e-12);
}

}  // namespace
}  // namespace tandem
