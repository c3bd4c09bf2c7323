#include "tandem/vo/dense_depth.h"

#include <cmath>
#include <limits>

namespace tandem::vo {

namespace {

// Two depths of the same surface (relative difference below 5 %).
bool Agree(float a, float b) { return std::abs(a - b) < 0.05f * std::min(a, b); }

}  // namespace

DepthMap WarpDepth(const DepthMap& depth, const PinholeCamera& camera, const SE3& T_target_source) {
  const int w = depth.width(), h = depth.height();
  constexpr float kNone = std::numeric_limits<float>::infinity();
  DepthMap zbuf(w, h, kNone);
  const Eigen::Matrix3f R = T_target_source.rotation().cast<float>();
  const Eigen::Vector3f t = T_target_source.translation().cast<float>();
  const float fx = float(camera.fx), fy = float(camera.fy), cx = float(camera.cx), cy = float(camera.cy);
  for (int y = 0; y < h; ++y) {
    const float ry = (float(y) - cy) / fy;
    for (int x = 0; x < w; ++x) {
      const float d = depth(x, y);
      if (!IsValidDepth(d)) continue;
      const Eigen::Vector3f p = R * Eigen::Vector3f((float(x) - cx) / fx * d, ry * d, d) + t;
      if (p.z() <= 1e-6f) continue;
      const int u = int(std::lround(fx * p.x() / p.z() + cx)), v = int(std::lround(fy * p.y() / p.z() + cy));
      if (u < 0 || v < 0 || u >= w || v >= h) continue;
      float& z = zbuf(u, v);
      if (p.z() < z) z = p.z();
    }
  }
  // Cracks: a pixel between two agreeing neighbours (left-right or
  // up-down) that is empty or clearly behind them takes their mean.
  DepthMap out(w, h, 0.0f);
  for (int y = 0; y < h; ++y)
    for (int x = 0; x < w; ++x) {
      const float z = zbuf(x, y);
      out(x, y) = std::isfinite(z) ? z : 0.0f;
      if (x == 0 || y == 0 || x + 1 == w || y + 1 == h) continue;
      for (const auto& [a, b] : {std::pair{zbuf(x - 1, y), zbuf(x + 1, y)}, std::pair{zbuf(x, y - 1), zbuf(x, y + 1)}}) {
        if (!std::isfinite(a) || !std::isfinite(b) || !Agree(a, b)) continue;
        const float m = 0.5f * (a + b);
        if (!std::isfinite(z) || z > 1.05f * m) {
          out(x, y) = m;
          break;
        }
      }
    }
  return out;
}

}  // namespace tandem::vo
