// Lambertian shading shared by the Renderer and the mesh vertex colours.
// Internal: not part of the public API.
#pragma once

#include <algorithm>
#include <cmath>
#include <vector>

#include <Eigen/Core>

namespace tandem::render::internal {

struct LightF {
  Eigen::Vector3f position;
  float intensity;
  float inv_falloff_sq;
};

/// albedo * (ambient + sum_l I_l max(0, n.l) / (1 + d^2 / f^2)); view-independent.
inline Eigen::Vector3f Shade(const Eigen::Vector3f& albedo, const Eigen::Vector3f& p_world,
                             const Eigen::Vector3f& n_world, float ambient, const LightF* lights,
                             int num_lights) {
  float irradiance = ambient;
  for (int i = 0; i < num_lights; ++i) {
    const Eigen::Vector3f to_light = lights[i].position - p_world;
    const float d2 = to_light.squaredNorm();
    const float cos_theta = n_world.dot(to_light);
    if (cos_theta <= 0.0f) continue;
    const float inv_d = 1.0f / std::sqrt(d2);
    irradiance += lights[i].intensity * cos_theta * inv_d / (1.0f + d2 * lights[i].inv_falloff_sq);
  }
  return albedo * irradiance;
}

/// The shading normal (world) of a surface point, given the local point.
inline Eigen::Vector3f ShadingNormal(int kind, const Eigen::Vector3f& flat_normal_world,
                                     const Eigen::Vector3f& p_local, const Eigen::Matrix3f& R_world_local) {
  if (kind == 1) {
    const float n = p_local.norm();
    return n > 1e-9f ? Eigen::Vector3f(R_world_local * (p_local / n)) : flat_normal_world;
  }
  if (kind == 2) {
    const float n = std::sqrt(p_local.x() * p_local.x() + p_local.y() * p_local.y());
    return n > 1e-9f ? Eigen::Vector3f(R_world_local * Eigen::Vector3f(p_local.x() / n, p_local.y() / n, 0.0f))
                     : flat_normal_world;
  }
  return flat_normal_world;
}

}  // namespace tandem::render::internal
