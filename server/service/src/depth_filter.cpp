#include "tandem/service/depth_filter.h"

#include <cmath>
#include <string>
#include <vector>

namespace tandem::service {

Status DepthConsistencyOptions::Validate() const {
  if (num_views < 0 || num_views > 16) return InvalidArgument("map.consistency_views must be in [0, 16]");
  if (num_views > 0 && (min_consistent_views < 1 || min_consistent_views > num_views)) {
    return InvalidArgument("map.consistency_min_views must be in [1, consistency_views = " +
                           std::to_string(num_views) + "]");
  }
  if (!(std::isfinite(max_relative_difference) && max_relative_difference > 0 && max_relative_difference < 1)) {
    return InvalidArgument("map.consistency_max_rel_diff must be in (0, 1)");
  }
  return Status::Ok();
}

DepthFilterStats DepthConsistencyFilter::Apply(uint64_t keyframe_id, DepthMap* depth, const PinholeCamera& camera,
                                               const SE3& T_world_cam, const PoseLookup& latest_pose) const {
  DepthFilterStats stats;
  for (float d : depth->pixels()) stats.input_pixels += IsValidDepth(d) ? 1 : 0;
  if (!enabled()) {
    stats.kept_pixels = stats.input_pixels;
    return stats;
  }
  // Per remembered view: the transform from this camera into it (float for
  // the per-pixel loop; depth is in VO units of a few metres at most).
  struct Target {
    Eigen::Matrix3f R;
    Eigen::Vector3f t;
    const View* view;
  };
  std::vector<Target> targets;
  for (const View& v : views_) {
    if (v.keyframe_id == keyframe_id) continue;  // a resent window: not its own witness
    SE3 T_world_view = v.T_world_cam;
    if (latest_pose) {
      if (auto p = latest_pose(v.keyframe_id)) T_world_view = *p;
    }
    const SE3 T_view_cam = T_world_view.inverse() * T_world_cam;
    targets.push_back({T_view_cam.rotation().cast<float>(), T_view_cam.translation().cast<float>(), &v});
  }
  stats.views_checked = targets.size();
  const float tau = float(options_.max_relative_difference);
  const int needed = options_.min_consistent_views;
  const float ifx = float(1.0 / camera.fx), ify = float(1.0 / camera.fy);
  const float cx = float(camera.cx), cy = float(camera.cy);
  for (int y = 0; y < depth->height(); ++y) {
    for (int x = 0; x < depth->width(); ++x) {
      float& z = (*depth)(x, y);
      if (!IsValidDepth(z)) continue;
      const Eigen::Vector3f p((float(x) - cx) * ifx * z, (float(y) - cy) * ify * z, z);
      int agreeing = 0;
      for (const Target& t : targets) {
        const Eigen::Vector3f q = t.R * p + t.t;
        if (!(q.z() > 0)) continue;
        const PinholeCamera& K = t.view->camera;
        const long u = std::lround(K.fx * q.x() / q.z() + K.cx);
        const long v = std::lround(K.fy * q.y() / q.z() + K.cy);
        if (u < 0 || v < 0 || u >= t.view->depth.width() || v >= t.view->depth.height()) continue;
        const float stored = t.view->depth(int(u), int(v));
        if (IsValidDepth(stored) && std::abs(q.z() - stored) <= tau * stored) ++agreeing;
        if (agreeing >= needed) break;
      }
      if (agreeing >= needed) {
        ++stats.kept_pixels;
      } else {
        z = 0.0f;
      }
    }
  }
  return stats;
}

void DepthConsistencyFilter::Remember(uint64_t keyframe_id, const DepthMap& depth, const PinholeCamera& camera,
                                      const SE3& T_world_cam) {
  if (!enabled()) return;
  for (auto it = views_.begin(); it != views_.end(); ++it) {
    if (it->keyframe_id == keyframe_id) {
      views_.erase(it);
      break;
    }
  }
  views_.push_back({keyframe_id, depth, camera, T_world_cam});
  while (views_.size() > size_t(options_.num_views)) views_.pop_front();
}

}  // namespace tandem::service
