#include "tandem/eval/mesh_metrics.h"

#include <algorithm>
#include <cmath>
#include <string>

#include "tandem/eval/internal/parallel.h"
#include "tandem/eval/point_kdtree.h"

namespace tandem::eval {
namespace {

constexpr size_t kMaxSamples = 50'000'000;

// The R2 sequence (Roberts 2018): the 2D Kronecker sequence from the plastic
// number, whose consecutive points spread evenly over the unit square.
constexpr double kPlastic = 1.32471795724474602596;
constexpr double kR2a = 1.0 / kPlastic;
constexpr double kR2b = 1.0 / (kPlastic * kPlastic);

}  // namespace

Status MeshSamplingOptions::Validate() const {
  if (target_count == 0 && !(std::isfinite(samples_per_m2) && samples_per_m2 > 0)) {
    return InvalidArgument("samples_per_m2 must be finite and > 0, got " + std::to_string(samples_per_m2));
  }
  if (target_count > kMaxSamples) {
    return InvalidArgument("target_count " + std::to_string(target_count) + " exceeds " + std::to_string(kMaxSamples));
  }
  return Status::Ok();
}

Status MeshEvalOptions::Validate() const {
  TANDEM_RETURN_IF_ERROR(sampling.Validate());
  if (!(std::isfinite(threshold_m) && threshold_m > 0)) {
    return InvalidArgument("threshold_m must be finite and > 0, got " + std::to_string(threshold_m));
  }
  return Status::Ok();
}

StatusOr<std::vector<Eigen::Vector3f>> SampleMeshSurface(const TriangleMesh& mesh, const MeshSamplingOptions& options) {
  TANDEM_RETURN_IF_ERROR(options.Validate());
  TANDEM_RETURN_IF_ERROR(mesh.Validate());
  if (mesh.empty()) return InvalidArgument("cannot sample a mesh without triangles");
  std::vector<double> areas(mesh.triangles.size());
  double total_area = 0;
  for (size_t i = 0; i < mesh.triangles.size(); ++i) {
    const Eigen::Vector3i& t = mesh.triangles[i];
    const Eigen::Vector3d a = mesh.vertices[size_t(t[0])].cast<double>();
    const Eigen::Vector3d b = mesh.vertices[size_t(t[1])].cast<double>();
    const Eigen::Vector3d c = mesh.vertices[size_t(t[2])].cast<double>();
    areas[i] = 0.5 * (b - a).cross(c - a).norm();
    if (!std::isfinite(areas[i])) return InvalidArgument("triangle " + std::to_string(i) + " has non-finite vertices");
    total_area += areas[i];
  }
  if (!(total_area > 0)) return InvalidArgument("the mesh has zero surface area");
  const double density = options.target_count > 0 ? double(options.target_count) / total_area : options.samples_per_m2;
  if (total_area * density > double(kMaxSamples)) {
    return InvalidArgument("sampling " + std::to_string(total_area) + " m^2 at " + std::to_string(density) +
                           " per m^2 exceeds " + std::to_string(kMaxSamples) + " samples");
  }

  std::vector<Eigen::Vector3f> samples;
  samples.reserve(size_t(total_area * density) + 1);
  double cumulative = 0;
  size_t emitted_target = 0;  // floor(cumulative area * density) so far
  uint64_t sequence_index = 0;
  for (size_t i = 0; i < mesh.triangles.size(); ++i) {
    cumulative += areas[i];
    // The small relative nudge keeps round totals (e.g. 1 m^2 * 1000) from
    // losing their last sample to floating-point summation.
    const size_t target = size_t(std::floor(cumulative * density * (1.0 + 1e-12)));
    const size_t count = target > emitted_target ? target - emitted_target : 0;
    emitted_target = std::max(emitted_target, target);
    if (count == 0) continue;
    const Eigen::Vector3i& t = mesh.triangles[i];
    const Eigen::Vector3d a = mesh.vertices[size_t(t[0])].cast<double>();
    const Eigen::Vector3d ab = mesh.vertices[size_t(t[1])].cast<double>() - a;
    const Eigen::Vector3d ac = mesh.vertices[size_t(t[2])].cast<double>() - a;
    for (size_t k = 0; k < count; ++k, ++sequence_index) {
      double u = std::fmod(0.5 + kR2a * double(sequence_index), 1.0);
      double v = std::fmod(0.5 + kR2b * double(sequence_index), 1.0);
      if (u + v > 1.0) {  // fold the upper half of the square onto the triangle
        u = 1.0 - u;
        v = 1.0 - v;
      }
      samples.push_back((a + u * ab + v * ac).cast<float>());
    }
  }
  return samples;
}

std::vector<uint8_t> ObservedMask(const std::vector<Eigen::Vector3f>& points_world,
                                  const std::vector<DepthView>& views, const ObservationOptions& options) {
  std::vector<uint8_t> mask(points_world.size(), 0);
  struct Prepared {
    Eigen::Matrix3d R_cam_world;
    Eigen::Vector3d t_cam_world;
  };
  std::vector<Prepared> prepared;
  for (const DepthView& v : views) {
    const SE3 T_cam_world = v.T_world_cam.inverse();
    prepared.push_back({T_cam_world.rotation(), T_cam_world.translation()});
  }
  internal::ParallelForChunks(points_world.size(), options.num_threads, [&](size_t b, size_t e) {
    for (size_t i = b; i < e; ++i) {
      const Eigen::Vector3d p = points_world[i].cast<double>();
      for (size_t k = 0; k < views.size() && !mask[i]; ++k) {
        const Eigen::Vector3d p_cam = prepared[k].R_cam_world * p + prepared[k].t_cam_world;
        if (!(p_cam.z() > 0)) continue;
        const Eigen::Vector2d uv = views[k].camera.Project(p_cam);
        const long x = std::lround(uv.x()), y = std::lround(uv.y());
        const DepthMap& depth = views[k].depth;
        if (x < 0 || y < 0 || x >= depth.width() || y >= depth.height()) continue;
        const float d = depth(int(x), int(y));
        if (!IsValidDepth(d)) continue;
        const double tolerance = std::max(options.abs_tolerance_m, options.rel_tolerance * double(d));
        if (std::abs(p_cam.z() - double(d)) < tolerance) mask[i] = 1;
      }
    }
  });
  return mask;
}

StatusOr<MeshMetrics> ComputeMeshMetrics(const std::vector<Eigen::Vector3f>& gt_samples,
                                         const std::vector<Eigen::Vector3f>& pred_samples,
                                         const MeshEvalOptions& options,
                                         const std::vector<uint8_t>& gt_completion_mask) {
  TANDEM_RETURN_IF_ERROR(options.Validate());
  if (gt_samples.empty()) return InvalidArgument("no ground-truth samples");
  if (pred_samples.empty()) return InvalidArgument("no predicted samples");
  if (!gt_completion_mask.empty() && gt_completion_mask.size() != gt_samples.size()) {
    return InvalidArgument("completion mask has " + std::to_string(gt_completion_mask.size()) + " entries for " +
                           std::to_string(gt_samples.size()) + " ground-truth samples");
  }
  std::vector<Eigen::Vector3f> gt_evaluated;
  if (!gt_completion_mask.empty()) {
    for (size_t i = 0; i < gt_samples.size(); ++i) {
      if (gt_completion_mask[i]) gt_evaluated.push_back(gt_samples[i]);
    }
    if (gt_evaluated.empty()) return FailedPrecondition("the completion mask selects no ground-truth sample");
  }
  const std::vector<Eigen::Vector3f>& gt_for_completion = gt_completion_mask.empty() ? gt_samples : gt_evaluated;

  MeshMetrics m;
  m.threshold_m = options.threshold_m;
  m.num_gt_samples = gt_samples.size();
  m.num_pred_samples = pred_samples.size();
  m.num_gt_samples_evaluated = gt_for_completion.size();

  const PointKdTree gt_tree(gt_samples);
  const std::vector<float> accuracy = gt_tree.NearestDistances(pred_samples, options.num_threads);
  const PointKdTree pred_tree(pred_samples);
  const std::vector<float> completion = pred_tree.NearestDistances(gt_for_completion, options.num_threads);

  double sum = 0;
  size_t within = 0;
  for (float d : accuracy) {
    sum += d;
    within += d < options.threshold_m;
  }
  m.accuracy_m = sum / double(accuracy.size());
  m.precision_ratio = double(within) / double(accuracy.size());
  sum = 0;
  within = 0;
  for (float d : completion) {
    sum += d;
    within += d < options.threshold_m;
  }
  m.completion_m = sum / double(completion.size());
  m.completion_ratio = double(within) / double(completion.size());
  return m;
}

StatusOr<MeshMetrics> EvaluateMesh(const TriangleMesh& gt, const TriangleMesh& pred, const MeshEvalOptions& options,
                                   const std::vector<DepthView>* observed_views,
                                   const ObservationOptions& observation) {
  TANDEM_RETURN_IF_ERROR(options.Validate());
  auto gt_samples = SampleMeshSurface(gt, options.sampling);
  if (!gt_samples.ok()) return Status(gt_samples.status().code(), "ground-truth mesh: " + gt_samples.status().message());
  auto pred_samples = SampleMeshSurface(pred, options.sampling);
  if (!pred_samples.ok()) {
    return Status(pred_samples.status().code(), "predicted mesh: " + pred_samples.status().message());
  }
  std::vector<uint8_t> mask;
  if (observed_views) {
    if (observed_views->empty()) return InvalidArgument("observed-only completion needs at least one depth view");
    ObservationOptions obs = observation;
    if (obs.num_threads == 0) obs.num_threads = options.num_threads;
    mask = ObservedMask(*gt_samples, *observed_views, obs);
  }
  return ComputeMeshMetrics(*gt_samples, *pred_samples, options, mask);
}

}  // namespace tandem::eval
