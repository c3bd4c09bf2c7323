#include "tandem/common/geometry.h"

#include <cmath>

#include <Eigen/LU>
#include <Eigen/SVD>

namespace tandem {
namespace {

// V(w) of the SE(3) exponential: t = V v.
Mat3 LeftJacobianSO3(const Vec3& w) {
  const double theta = w.norm();
  const Mat3 W = Hat(w);
  if (theta < 1e-8) return Mat3::Identity() + 0.5 * W + W * W / 6.0;
  const double t2 = theta * theta;
  return Mat3::Identity() + (1.0 - std::cos(theta)) / t2 * W + (theta - std::sin(theta)) / (t2 * theta) * W * W;
}

// The Sim(3) analogue: t = W(w, sigma) v.
Mat3 Sim3TranslationJacobian(const Vec3& w, double sigma) {
  const double theta = w.norm();
  const Mat3 Wh = Hat(w);
  const Mat3 I = Mat3::Identity();
  const double es = std::exp(sigma);
  const bool small_sigma = std::abs(sigma) < 1e-6;
  const double C = small_sigma ? 1.0 + sigma / 2.0 + sigma * sigma / 6.0 : (es - 1.0) / sigma;
  double a, b;
  if (theta < 1e-6) {
    if (small_sigma) {
      a = 0.5 + sigma / 3.0;
      b = 1.0 / 6.0 + sigma / 12.0;
    } else {
      a = ((sigma - 1.0) * es + 1.0) / (sigma * sigma);
      b = (es * (0.5 * sigma * sigma - sigma + 1.0) - 1.0) / (sigma * sigma * sigma);
    }
  } else {
    const double A = es * std::sin(theta);
    const double B = es * std::cos(theta);
    const double t2 = theta * theta;
    const double denom = sigma * sigma + t2;
    a = (A * sigma + (1.0 - B) * theta) / (theta * denom);
    b = (C - ((B - 1.0) * sigma + A * theta) / denom) / t2;
  }
  return C * I + a * Wh + b * Wh * Wh;
}

}  // namespace

Mat3 Hat(const Vec3& w) {
  Mat3 W;
  W << 0, -w.z(), w.y(), w.z(), 0, -w.x(), -w.y(), w.x(), 0;
  return W;
}

Eigen::Quaterniond ExpSO3(const Vec3& w) {
  const double theta = w.norm();
  if (theta < 1e-10) {
    // First-order quaternion, then normalised: exact to O(theta^3).
    return Eigen::Quaterniond(1.0, 0.5 * w.x(), 0.5 * w.y(), 0.5 * w.z()).normalized();
  }
  return Eigen::Quaterniond(Eigen::AngleAxisd(theta, w / theta));
}

Vec3 LogSO3(const Eigen::Quaterniond& q_in) {
  Eigen::Quaterniond q = q_in.normalized();
  if (q.w() < 0) q.coeffs() = -q.coeffs();  // angle in [0, pi]
  const Vec3 v = q.vec();
  const double s = v.norm();
  if (s < 1e-10) return 2.0 * v / q.w();
  const double theta = 2.0 * std::atan2(s, q.w());
  return theta / s * v;
}

SE3::SE3(const Mat4& T) : t_(T.block<3, 1>(0, 3)) {
  Eigen::JacobiSVD<Mat3> svd(T.block<3, 3>(0, 0), Eigen::ComputeFullU | Eigen::ComputeFullV);
  Mat3 R = svd.matrixU() * svd.matrixV().transpose();
  if (R.determinant() < 0) {
    Mat3 U = svd.matrixU();
    U.col(2) *= -1.0;
    R = U * svd.matrixV().transpose();
  }
  q_ = Eigen::Quaterniond(R).normalized();
}

SE3 SE3::Exp(const Vec6& xi) {
  const Vec3 v = xi.head<3>();
  const Vec3 w = xi.tail<3>();
  return {ExpSO3(w), LeftJacobianSO3(w) * v};
}

Vec6 SE3::Log() const {
  const Vec3 w = LogSO3(q_);
  Vec6 xi;
  xi.head<3>() = LeftJacobianSO3(w).lu().solve(t_);
  xi.tail<3>() = w;
  return xi;
}

Mat4 SE3::matrix() const {
  Mat4 T = Mat4::Identity();
  T.block<3, 3>(0, 0) = rotation();
  T.block<3, 1>(0, 3) = t_;
  return T;
}

Eigen::Matrix<double, 3, 4> SE3::matrix3x4() const { return matrix().topRows<3>(); }

SE3 SE3::inverse() const {
  const Eigen::Quaterniond qi = q_.conjugate();
  return {qi, -(qi * t_)};
}

SE3 Interpolate(const SE3& a, const SE3& b, double alpha) {
  const Eigen::Quaterniond q = a.quaternion().slerp(alpha, b.quaternion());
  const Vec3 t = (1.0 - alpha) * a.translation() + alpha * b.translation();
  return {q, t};
}

double RotationAngle(const SE3& T) { return LogSO3(T.quaternion()).norm(); }

Sim3 Sim3::Exp(const Vec7& xi) {
  const Vec3 v = xi.head<3>();
  const Vec3 w = xi.segment<3>(3);
  const double sigma = xi(6);
  return {std::exp(sigma), ExpSO3(w), Sim3TranslationJacobian(w, sigma) * v};
}

Vec7 Sim3::Log() const {
  const Vec3 w = LogSO3(quaternion());
  const double sigma = std::log(scale_);
  Vec7 xi;
  xi.head<3>() = Sim3TranslationJacobian(w, sigma).lu().solve(translation());
  xi.segment<3>(3) = w;
  xi(6) = sigma;
  return xi;
}

Mat4 Sim3::matrix() const {
  Mat4 T = Mat4::Identity();
  T.block<3, 3>(0, 0) = scale_ * rotation();
  T.block<3, 1>(0, 3) = translation();
  return T;
}

Sim3 Sim3::inverse() const {
  const Eigen::Quaterniond qi = quaternion().conjugate();
  const double si = 1.0 / scale_;
  return {si, qi, -si * (qi * translation())};
}

Sim3 Sim3::operator*(const Sim3& o) const {
  return {scale_ * o.scale_, quaternion() * o.quaternion(), scale_ * (quaternion() * o.translation()) + translation()};
}

SE3 Sim3::TransformPose(const SE3& T_world_cam) const {
  return {quaternion() * T_world_cam.quaternion(), (*this) * T_world_cam.translation()};
}

}  // namespace tandem
