// Reconstruction accuracy of a mesh against a ground-truth mesh, as in iMAP
// (Sucar et al. 2021) and TANDEM (Koestler et al. 2021): both surfaces are
// sampled densely and uniformly by area, and point-to-point nearest
// distances between the two sample sets give
//   accuracy          mean distance predicted sample -> nearest GT sample
//   completion        mean distance GT sample -> nearest predicted sample
//   completion ratio  share of GT samples within `threshold_m` of the prediction
//   precision ratio   share of predicted samples within `threshold_m` of GT
// All distances in metres. Optionally the GT samples used for completion are
// restricted to the surface the sequence observed (KeepObservedPoints), so
// that unseen walls do not count as missing. Accuracy always uses all GT
// samples.
#pragma once

#include <cstddef>
#include <cstdint>
#include <vector>

#include <Eigen/Core>

#include "tandem/common/camera.h"
#include "tandem/common/geometry.h"
#include "tandem/common/image.h"
#include "tandem/common/mesh.h"
#include "tandem/common/status.h"

namespace tandem::eval {

/// One sample per 0.5 cm^2 of surface.
constexpr double kDefaultSamplesPerM2 = 20000.0;
/// The 5 cm completion threshold of iMAP/TANDEM.
constexpr double kDefaultCompletionThresholdM = 0.05;

struct MeshSamplingOptions {
  double samples_per_m2 = kDefaultSamplesPerM2;
  /// When > 0, overrides the density: about this many samples in total.
  size_t target_count = 0;

  Status Validate() const;
};

/// Deterministic area-uniform samples of the mesh surface: triangle i gets
/// round-carried area_i * density samples (so the count is exactly
/// floor(total area * density) up to rounding), placed by a low-discrepancy
/// (R2) sequence folded into the triangle. The same mesh always gives the
/// same points. Fails on an invalid mesh or a sample count above 50 million.
StatusOr<std::vector<Eigen::Vector3f>> SampleMeshSurface(const TriangleMesh& mesh,
                                                         const MeshSamplingOptions& options = {});

/// A depth frame of the sequence: z-depth image, intrinsics, camera pose.
struct DepthView {
  PinholeCamera camera;
  SE3 T_world_cam;
  DepthMap depth;
};

struct ObservationOptions {
  /// A point counts as seen by a frame if it projects inside it, in front,
  /// and |z - depth(pixel)| < max(abs_tolerance_m, rel_tolerance * depth).
  double abs_tolerance_m = 0.02;
  double rel_tolerance = 0.02;
  int num_threads = 0;  // 0: all hardware threads
};

/// Per point: 1 if some view observed it (see ObservationOptions), else 0.
std::vector<uint8_t> ObservedMask(const std::vector<Eigen::Vector3f>& points_world,
                                  const std::vector<DepthView>& views, const ObservationOptions& options = {});

struct MeshEvalOptions {
  MeshSamplingOptions sampling;
  double threshold_m = kDefaultCompletionThresholdM;
  int num_threads = 0;  // 0: all hardware threads

  Status Validate() const;
};

struct MeshMetrics {
  size_t num_pred_samples = 0;
  size_t num_gt_samples = 0;            // all GT samples (used for accuracy)
  size_t num_gt_samples_evaluated = 0;  // GT samples used for completion
  double accuracy_m = 0;
  double completion_m = 0;
  double completion_ratio = 0;
  double precision_ratio = 0;
  double threshold_m = kDefaultCompletionThresholdM;
};

/// Metrics from sample sets. `gt_completion_mask`, when non-empty (one entry
/// per GT sample), selects the GT samples used for completion. Fails on an
/// empty set or a mask of the wrong size / selecting nothing.
StatusOr<MeshMetrics> ComputeMeshMetrics(const std::vector<Eigen::Vector3f>& gt_samples,
                                         const std::vector<Eigen::Vector3f>& pred_samples,
                                         const MeshEvalOptions& options = {},
                                         const std::vector<uint8_t>& gt_completion_mask = {});

/// Samples both meshes and computes the metrics; with `observed_views`
/// non-null, completion uses only the GT samples they observed.
StatusOr<MeshMetrics> EvaluateMesh(const TriangleMesh& gt, const TriangleMesh& pred,
                                   const MeshEvalOptions& options = {},
                                   const std::vector<DepthView>* observed_views = nullptr,
                                   const ObservationOptions& observation = {});

}  // namespace tandem::eval
