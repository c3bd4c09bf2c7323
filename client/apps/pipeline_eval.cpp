#include "pipeline_eval.h"

#include <cmath>
#include <cstdio>
#include <map>

#include "bench_report.h"

namespace tandem::apps {

service::DepthObserver FusedDepthLog::Observer() const {
  return [state = state_](const std::string& session_id, uint64_t id, const DepthMap& d, const PinholeCamera& camera,
                          const SE3&) {
    std::lock_guard<std::mutex> lock(state->mutex);
    for (auto& [session, f] : state->fused) {
      // A reference's pixels confirmed one window later join its depth.
      if (session != session_id || f.keyframe_id != id || f.depth.size() != d.size()) continue;
      for (size_t p = 0; p < d.size(); ++p) {
        if (IsValidDepth(d.data()[p])) f.depth.data()[p] = d.data()[p];
      }
      return;
    }
    state->fused.push_back({session_id, FusedDepth{id, d, camera}});
  };
}

std::vector<FusedDepth> FusedDepthLog::Of(const std::string& session_id) const {
  std::lock_guard<std::mutex> lock(state_->mutex);
  std::vector<FusedDepth> out;
  for (const auto& [session, f] : state_->fused) {
    if (session == session_id) out.push_back(f);
  }
  return out;
}

// Along a short, nearly straight path the rotation about the path is barely
// determined by the positions the ATE aligns, and a mesh evaluated through
// that alignment carries its error (demo, 90 frames: 0.9 degrees, 6 cm at
// 4 m; mesh accuracy 15.8 cm with it, 15.3 without).
OrientationResidual ResidualRotation(const Trajectory& gt, const Trajectory& est, const Sim3& T_gt_vo) {
  OrientationResidual r;
  r.refined = T_gt_vo;
  std::map<long long, const SE3*> by_time;
  for (const StampedPose& p : gt) by_time[std::llround(p.timestamp * 1e6)] = &p.T_world_cam;
  Eigen::Vector4d sum = Eigen::Vector4d::Zero();
  Vec3 centroid = Vec3::Zero();
  for (const StampedPose& p : est) {
    auto it = by_time.find(std::llround(p.timestamp * 1e6));
    if (it == by_time.end()) continue;
    const Eigen::Quaterniond q = it->second->quaternion() * (T_gt_vo.quaternion() * p.T_world_cam.quaternion()).inverse();
    Eigen::Vector4d v = q.coeffs();
    if (sum.dot(v) < 0) v = -v;  // one hemisphere
    sum += v;
    centroid += it->second->translation();
    ++r.frames;
  }
  if (r.frames == 0 || sum.norm() == 0) return r;
  centroid /= double(r.frames);
  sum.normalize();
  const Eigen::Quaterniond mean(sum(3), sum(0), sum(1), sum(2));  // coeffs() is x y z w
  r.angle_deg = Eigen::AngleAxisd(mean).angle() * 180.0 / M_PI;
  const SE3 about_centroid(mean, centroid - mean * centroid);
  r.refined = Sim3(1.0, about_centroid) * T_gt_vo;
  return r;
}

MapEvaluation EvaluateMap(const Dataset& dataset, const PipelineSessionResult& run, size_t index,
                          const std::vector<FusedDepth>& fused, const TriangleMesh& mesh,
                          const TriangleMesh* gt_mesh, const MapEvalOptions& options) {
  const PipelineMap& map = run.maps.at(index);
  MapEvaluation e;
  e.number = index + 1;
  e.session_id = map.credentials.session_id;
  e.frames = map.trajectory.size();
  if (!map.trajectory.empty()) {
    e.first_timestamp = map.trajectory.front().timestamp;
    e.last_timestamp = map.trajectory.back().timestamp;
  }
  // This map's keyframes: ids from its first to the next map's first.
  const uint64_t first_id = map.first_keyframe_id;
  const uint64_t end_id = index + 1 < run.maps.size() ? run.maps[index + 1].first_keyframe_id : UINT64_MAX;
  auto ours = [&](uint64_t id) { return id >= first_id && id < end_id; };
  for (const auto& [id, frame] : run.keyframe_frame) e.keyframes += ours(id) ? 1 : 0;

  // Ground truth over this map's frames (they are a contiguous stretch).
  Trajectory gt;
  for (const StampedPose& p : dataset.ground_truth()) {
    if (p.timestamp >= e.first_timestamp - 1e-9 && p.timestamp <= e.last_timestamp + 1e-9) gt.push_back(p);
  }
  Sim3 T_gt_vo;
  if (map.trajectory.empty()) {
    e.trajectory_error = "no tracked frames";
  } else {
    auto traj = eval::EvaluateTrajectory(gt, map.trajectory);
    if (traj.ok()) {
      e.trajectory = std::move(*traj);
      T_gt_vo = e.trajectory->ate.T_ref_est;
      e.scale = T_gt_vo.scale();
      e.residual = ResidualRotation(gt, map.trajectory, T_gt_vo);
    } else {
      e.trajectory_error = traj.status().message();
    }
  }

  const PinholeCamera& K = dataset.camera();
  std::vector<eval::DepthView> views;  // what this map's keyframes saw (mesh completion)
  if (e.scale > 0) {
    eval::DepthEvalOptions de;
    de.scaling = eval::DepthScaling::kGiven;
    de.scale = e.scale;
    std::map<size_t, DepthMap> gt_cache;
    auto gt_depth = [&](uint64_t kf, const DepthMap** out) -> bool {
      auto f = run.keyframe_frame.find(kf);
      if (!ours(kf) || f == run.keyframe_frame.end()) return false;
      auto it = gt_cache.find(f->second);
      if (it == gt_cache.end()) {
        auto frame = dataset.Load(f->second);
        if (!frame.ok() || frame->depth.empty()) return false;
        if (frame->has_pose) views.push_back({K, frame->T_world_cam, frame->depth});
        it = gt_cache.emplace(f->second, std::move(frame->depth)).first;
      }
      *out = &it->second;
      return true;
    };
    for (const FusedDepth& f : fused) {
      const DepthMap* g = nullptr;
      if (!gt_depth(f.keyframe_id, &g)) continue;
      auto m = eval::ComputeDepthMetrics(bench::ResampleToCamera(*g, K, f.camera), f.depth, de);
      if (m.ok()) e.mvs_depth.Add(*m);
    }
    for (const RenderedSample& r : run.rendered) {
      const DepthMap* g = nullptr;
      if (!gt_depth(r.keyframe_id, &g)) continue;
      auto m = eval::ComputeDepthMetrics(*g, r.depth, de);
      if (m.ok()) e.raycast_depth.Add(*m);
    }
  }

  e.mesh_triangles = mesh.triangles.size();
  if (gt_mesh == nullptr || gt_mesh->triangles.empty()) {
    e.mesh_note = "no ground-truth mesh";
  } else if (e.scale <= 0) {
    e.mesh_note = "no ATE alignment to bring it into the ground-truth frame";
  } else if (mesh.triangles.empty()) {
    e.mesh_note = "the session's mesh is empty";
  } else {
    auto evaluate = [&](const Sim3& T, TriangleMesh* keep) -> std::optional<eval::MeshMetrics> {
      TriangleMesh aligned = mesh;
      for (auto& v : aligned.vertices) v = (T * v.cast<double>()).cast<float>();
      eval::MeshEvalOptions me;
      me.sampling.target_count = options.mesh_samples;
      auto m = eval::EvaluateMesh(*gt_mesh, aligned, me, views.empty() ? nullptr : &views);
      if (keep != nullptr) *keep = std::move(aligned);
      if (!m.ok()) {
        e.mesh_note = m.status().message();
        return std::nullopt;
      }
      return *m;
    };
    e.mesh = evaluate(T_gt_vo, &e.mesh_aligned);
    if (e.mesh && e.residual.frames > 0) e.mesh_refined = evaluate(e.residual.refined, nullptr);
  }
  return e;
}

namespace {
void PrintDepth(const char* what, const eval::DepthMetricsAccumulator& acc) {
  if (acc.num_images() == 0) {
    std::printf("  %-34s no images\n", what);
    return;
  }
  const eval::DepthMetrics m = acc.MeanOverImages();
  std::printf("  %-34s %4zu images  Abs %6.2f cm  abs-rel %.3f  a1 %5.1f %%  a2 %5.1f %%  d1 %5.1f %%\n", what,
              acc.num_images(), m.abs_cm(), m.abs_rel, 100 * m.a1, 100 * m.a2, 100 * m.d1);
}
}  // namespace

void PrintMapEvaluation(const MapEvaluation& e, size_t num_maps) {
  std::printf("-- session %zu of %zu: %s, map %zu", e.number, num_maps,
              e.session_id.empty() ? "(none opened)" : e.session_id.c_str(), e.number);
  if (e.number > 1) std::printf(" (after VO reset %zu, its own frame and scale)", e.number - 1);
  std::printf(": %zu frames (t %.3f .. %.3f s), %zu keyframes\n", e.frames, e.first_timestamp, e.last_timestamp,
              e.keyframes);
  if (e.trajectory) {
    const eval::ErrorStatistics& a = e.trajectory->ate.translation_m;
    std::printf("trajectory: ATE (Sim(3)) rmse %.4f m  mean %.4f m  max %.4f m over %zu frames (scale %.4f)\n", a.rmse,
                a.mean, a.max, a.count, e.scale);
    std::printf("trajectory: orientations after that alignment differ from the ground truth's by %.2f deg on average "
                "(the position-only Sim(3) leaves the rotation about a short path loose)\n",
                e.residual.angle_deg);
  } else {
    std::printf("trajectory: no ATE: %s\n", e.trajectory_error.c_str());
  }
  std::printf("depth vs the renderer's ground truth (VO depth x the Sim(3) scale):\n");
  PrintDepth("MVS depth as fused (conf. masked)", e.mvs_depth);
  PrintDepth("ray-cast depth sent to the client", e.raycast_depth);
  if (e.mesh) {
    std::printf("mesh vs ground truth (%zu triangles, Sim(3)-aligned): accuracy %.2f cm  completion %.2f cm  "
                "completion ratio (< %.0f cm) %.1f %%\n",
                e.mesh_triangles, 100 * e.mesh->accuracy_m, 100 * e.mesh->completion_m, 100 * e.mesh->threshold_m,
                100 * e.mesh->completion_ratio);
    if (e.mesh_refined) {
      std::printf("  with the alignment's %.2f deg rotation residual removed: accuracy %.2f cm  completion %.2f cm  "
                  "completion ratio %.1f %%\n",
                  e.residual.angle_deg, 100 * e.mesh_refined->accuracy_m, 100 * e.mesh_refined->completion_m,
                  100 * e.mesh_refined->completion_ratio);
    }
  } else {
    std::printf("mesh: %zu triangles; no evaluation (%s)\n", e.mesh_triangles, e.mesh_note.c_str());
  }
}

CombinedAte CombineAte(const std::vector<MapEvaluation>& maps) {
  CombinedAte c;
  double sum_sq = 0;
  for (const MapEvaluation& e : maps) {
    if (!e.trajectory) continue;
    ++c.maps;
    for (double err : e.trajectory->ate.errors_m) sum_sq += err * err;
    c.frames += e.trajectory->ate.errors_m.size();
  }
  if (c.frames > 0) c.rmse_m = std::sqrt(sum_sq / double(c.frames));
  return c;
}

void AddStageTotals(const service::StageTotals& t, service::StageTotals* s) {
  s->keyframes += t.keyframes;
  s->features_ms += t.features_ms;
  s->map_jobs += t.map_jobs;
  s->depth_estimates += t.depth_estimates;
  s->depth_ms += t.depth_ms;
  s->fusions += t.fusions;
  s->fusion_ms += t.fusion_ms;
  s->meshing_ms += t.meshing_ms;
  s->draco_ms += t.draco_ms;
  s->raycasts += t.raycasts;
  s->raycast_ms += t.raycast_ms;
  s->depth_png_ms += t.depth_png_ms;
  s->depth_pixels_predicted += t.depth_pixels_predicted;
  s->depth_pixels_fused += t.depth_pixels_fused;
  s->unconfirmed_references += t.unconfirmed_references;
  s->map_job_ms += t.map_job_ms;
  s->draco_blocks += t.draco_blocks;
  s->draco_bytes += t.draco_bytes;
  s->draco_triangles += t.draco_triangles;
}

}  // namespace tandem::apps
