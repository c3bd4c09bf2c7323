// Rigid (SE(3)) and similarity (Sim(3)) transforms on Eigen, with the
// exponential and logarithm maps, composition and interpolation.
//
// Naming: `T_a_b` maps coordinates in frame b to frame a, so
// `p_a = T_a_b * p_b` and `T_a_c = T_a_b * T_b_c`. Tangent vectors are
// ordered (translation, rotation): xi = (v, w) for SE(3), and
// (v, w, sigma) with scale = exp(sigma) for Sim(3).
#pragma once

#include <Eigen/Core>
#include <Eigen/Geometry>

namespace tandem {

using Vec3 = Eigen::Vector3d;
using Vec6 = Eigen::Matrix<double, 6, 1>;
using Vec7 = Eigen::Matrix<double, 7, 1>;
using Mat3 = Eigen::Matrix3d;
using Mat4 = Eigen::Matrix4d;

/// Skew-symmetric matrix [w]x with [w]x v = w x v.
Mat3 Hat(const Vec3& w);

/// SO(3) exponential (Rodrigues) and logarithm; log returns the rotation
/// vector with angle in [0, pi].
Eigen::Quaterniond ExpSO3(const Vec3& w);
Vec3 LogSO3(const Eigen::Quaterniond& q);

/// A rigid transform: rotation (unit quaternion) and translation.
class SE3 {
 public:
  SE3() : q_(Eigen::Quaterniond::Identity()), t_(Vec3::Zero()) {}
  SE3(const Eigen::Quaterniond& q, const Vec3& t) : q_(q.normalized()), t_(t) {}
  SE3(const Mat3& R, const Vec3& t) : q_(Eigen::Quaterniond(R).normalized()), t_(t) {}
  /// From a 4x4 homogeneous matrix; the rotation block is re-orthonormalised.
  explicit SE3(const Mat4& T);

  static SE3 Identity() { return {}; }
  static SE3 Exp(const Vec6& xi);
  Vec6 Log() const;

  const Eigen::Quaterniond& quaternion() const { return q_; }
  Mat3 rotation() const { return q_.toRotationMatrix(); }
  const Vec3& translation() const { return t_; }
  Vec3& translation() { return t_; }
  Mat4 matrix() const;
  Eigen::Matrix<double, 3, 4> matrix3x4() const;

  SE3 inverse() const;
  SE3 operator*(const SE3& other) const { return {q_ * other.q_, t_ + q_ * other.t_}; }
  Vec3 operator*(const Vec3& p) const { return q_ * p + t_; }

  template <typename Scalar>
  Eigen::Transform<Scalar, 3, Eigen::Isometry> cast() const {
    Eigen::Transform<Scalar, 3, Eigen::Isometry> T;
    T.setIdentity();
    T.linear() = rotation().template cast<Scalar>();
    T.translation() = t_.template cast<Scalar>();
    return T;
  }

 private:
  Eigen::Quaterniond q_;
  Vec3 t_;
};

/// Geodesic interpolation: alpha = 0 gives a, alpha = 1 gives b. Rotation by
/// slerp, translation linearly (the usual choice for trajectories).
SE3 Interpolate(const SE3& a, const SE3& b, double alpha);

/// Rotation angle (radians) and translation norm of a transform.
double RotationAngle(const SE3& T);

/// A similarity transform p -> s R p + t.
class Sim3 {
 public:
  Sim3() = default;
  Sim3(double scale, const Eigen::Quaterniond& q, const Vec3& t) : scale_(scale), rigid_(q, t) {}
  Sim3(double scale, const SE3& rigid) : scale_(scale), rigid_(rigid) {}

  static Sim3 Identity() { return {}; }
  static Sim3 Exp(const Vec7& xi);
  Vec7 Log() const;

  double scale() const { return scale_; }
  Mat3 rotation() const { return rigid_.rotation(); }
  const Eigen::Quaterniond& quaternion() const { return rigid_.quaternion(); }
  const Vec3& translation() const { return rigid_.translation(); }
  Mat4 matrix() const;

  Sim3 inverse() const;
  Sim3 operator*(const Sim3& o) const;
  Vec3 operator*(const Vec3& p) const { return scale_ * (rigid_.quaternion() * p) + rigid_.translation(); }
  /// Applies this similarity to a camera pose T_world_cam (the camera keeps
  /// its metric frame; only its placement in the world is scaled).
  SE3 TransformPose(const SE3& T_world_cam) const;

 private:
  double scale_ = 1.0;
  SE3 rigid_;
};

}  // namespace tandem
