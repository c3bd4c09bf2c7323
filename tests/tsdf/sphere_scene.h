// The analytic test scene of the TSDF tests: a sphere seen from all around
// by a small pinhole camera, with exact z-depth maps.
#pragma once

#include <cmath>
#include <vector>

#include "tandem/common/camera.h"
#include "tandem/common/geometry.h"
#include "tandem/common/image.h"

namespace tandem::tsdf::test_scene {

// Camera looking at `target` from `eye` (z forward, y down-ish).
inline SE3 LookAt(const Vec3& eye, const Vec3& target) {
  const Vec3 z = (target - eye).normalized();
  Vec3 x = z.cross(Vec3(0, 0, 1));
  if (x.norm() < 1e-6) x = Vec3(1, 0, 0);
  x.normalize();
  const Vec3 y = z.cross(x);
  Mat3 R;
  R.col(0) = x;
  R.col(1) = y;
  R.col(2) = z;
  return SE3(R, eye);
}

// Exact z-depth of a sphere seen by a pinhole camera.
inline DepthMap SphereDepth(const PinholeCamera& K, const SE3& T_world_cam, const Vec3& centre, double radius) {
  DepthMap d(K.width, K.height, 0.0f);
  const Vec3 c = T_world_cam.inverse() * centre;
  for (int v = 0; v < K.height; ++v) {
    for (int u = 0; u < K.width; ++u) {
      const Vec3 ray = K.Unproject(u, v, 1.0);  // z = 1
      // |t ray - c|^2 = r^2
      const double a = ray.squaredNorm(), b = -2 * ray.dot(c), cc = c.squaredNorm() - radius * radius;
      const double disc = b * b - 4 * a * cc;
      if (disc < 0) continue;
      const double t = (-b - std::sqrt(disc)) / (2 * a);
      if (t > 0) d(u, v) = float(t);
    }
  }
  return d;
}

inline const PinholeCamera kCam{200, 200, 79.5, 59.5, 160, 120};
inline const Vec3 kCentre(0.03, -0.02, 0.01);  // off the block grid on purpose
inline constexpr double kRadius = 0.3;

inline std::vector<SE3> SphereViews() {
  std::vector<SE3> views;
  for (int i = 0; i < 12; ++i) {
    const double a = 2 * M_PI * i / 12;
    views.push_back(LookAt(kCentre + Vec3(1.2 * std::cos(a), 1.2 * std::sin(a), 0.3 * std::sin(3 * a)), kCentre));
  }
  // The poles, so the fused sphere is closed.
  views.push_back(LookAt(kCentre + Vec3(0.1, 0.0, 1.2), kCentre));
  views.push_back(LookAt(kCentre + Vec3(0.0, 0.1, -1.2), kCentre));
  return views;
}

}  // namespace tandem::tsdf::test_scene
