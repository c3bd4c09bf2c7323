// The sliding window of keyframes and its windowed photometric bundle
// adjustment (DSO sec. 2.2-2.3): keyframe poses (T_world_cam), affine
// brightness (a, b) and the inverse depths of active points, on
// Huber-robust residuals of the 8-pixel pattern, one residual block per
// (point, target keyframe).
//
// Two solvers share the residuals, the outlier rules and the prior:
//  - BaSolver::kCeres (default, the design): a ceres::Problem with
//    parameter blocks pose (7 numbers, SE(3) manifold, right perturbation),
//    affine (a, b) and inverse depth; analytic Jacobians
//    (ceres::SizedCostFunction); the inverse depths are eliminated first
//    (DENSE_SCHUR or SPARSE_SCHUR with an explicit elimination ordering).
//  - BaSolver::kOwnLm: the project's Levenberg-Marquardt with the Schur
//    complement on the inverse depths (kept for comparison; see
//    tandem_bench_vo --compare-solvers).
//
// Old keyframes leave by marginalization: the residuals of the points they
// host are linearized and Schur-complemented, with the keyframe's own
// variables, into a linear prior E(x) = 0.5 dx^T H dx + b^T dx on the
// remaining keyframes (DSO, VINS-Mono); in Ceres it is one cost function.
// First-estimate Jacobians: a keyframe that enters the prior keeps that
// linearization point for good; the geometric Jacobians of every residual
// that involves it are evaluated there (residuals and image gradients at the
// current estimate, as DSO), so the prior and the residuals agree on the
// unobservable directions (gauge and scale).
#pragma once

#include <array>
#include <memory>
#include <string>
#include <vector>

#include <Eigen/Core>

#include "tandem/common/geometry.h"
#include "tandem/common/image.h"
#include "tandem/common/status.h"
#include "tandem/vo/frame_pyramid.h"
#include "tandem/vo/photometric.h"
#include "tandem/vo/points.h"

namespace tandem::vo {

/// A point whose inverse depth the bundle adjustment estimates.
struct ActivePoint {
  float u = 0, v = 0;  ///< host pixel (level 0)
  std::array<float, kPatternSize> color{};
  std::array<float, kPatternSize> weight{};
  double idepth = 1.0;  ///< inverse z-depth in the host (VO scale); optimized
  int num_good_residuals = 0;  ///< after the last optimization
  /// Keyframes (ids) whose residual of this point was an outlier: it is
  /// dropped for good (DSO's residual state OUTLIER), e.g. under occlusion.
  std::vector<int> outlier_targets;
};

struct Keyframe {
  int id = 0;                ///< keyframe counter (0, 1, ...)
  size_t frame_index = 0;    ///< index of the frame in the input
  double timestamp = 0.0;
  double exposure = 0.0;     ///< 0 = unknown
  FramePyramid pyramid;      ///< photometrically corrected image pyramid
  ImageF image;              ///< input grey image (what the server gets)
  /// State: T_world_cam as (tx, ty, tz, qx, qy, qz, qw) and (a, b); the BA
  /// updates poses on the right, T Exp(delta).
  std::array<double, 7> pose{0, 0, 0, 0, 0, 0, 1};
  std::array<double, 2> light{0, 0};
  /// First-estimate linearization point, fixed once the keyframe enters the
  /// marginalization prior (has_linearization_point).
  bool has_linearization_point = false;
  std::array<double, 7> pose_lin{0, 0, 0, 0, 0, 0, 1};
  std::array<double, 2> light_lin{0, 0};
  std::vector<ImmaturePoint> immature;
  std::vector<ActivePoint> points;
  /// Residual energy (sum over the pattern, DSO's Huber energy) above which
  /// a residual with this keyframe as host or target is an outlier; set from
  /// its residuals' distribution at its first optimization (0 = not yet).
  double energy_threshold = 0.0;

  SE3 T_world_cam() const;
  void SetPose(const SE3& T_world_cam);
  AffineLight affine() const { return {light[0], light[1]}; }
};

/// Which solver runs the windowed bundle adjustment.
enum class BaSolver { kCeres, kOwnLm };
const char* BaSolverName(BaSolver solver);
StatusOr<BaSolver> ParseBaSolver(const std::string& name);

struct WindowOptions {
  BaSolver solver = BaSolver::kCeres;  ///< ceres (default) | lm (own Levenberg-Marquardt)
  /// Ceres' linear solver: DENSE_SCHUR (false) or SPARSE_SCHUR (true);
  /// both eliminate the inverse depths first.
  bool ceres_sparse_schur = false;
  int max_keyframes = 7;              ///< window size (DSO: 7)
  int target_active_points = 2000;    ///< active points over the window
  int max_iterations = 6;             ///< LM iterations (accepted or not) per keyframe
  /// Time limit per optimization, applied only when use_time_limit
  /// (real-time mode). Offline runs are iteration-limited, hence repeatable.
  double max_solver_time_s = 0.25;
  bool use_time_limit = false;        ///< set by VisualOdometry from VoOptions::real_time
  double huber_threshold = 9.0;       ///< per pattern pixel (intensity units)
  /// Energy threshold of a keyframe's residuals (DSO's frameEnergyTH):
  /// (c * const + (1 - c) * factor * sqrt(E_q))^2 with E_q the quantile
  /// `energy_quantile` of the energies of the residuals in that keyframe
  /// (c = energy_const_weight, const = energy_const), capped by
  /// outlier_energy. A residual is an outlier above max(host, target).
  double outlier_energy = 12.0 * 12.0 * kPatternSize;
  double energy_quantile = 0.7;       ///< DSO: 0.7
  double energy_quantile_factor = 1.5;  ///< DSO: 1.5
  double energy_const = 26.0;         ///< DSO: 26
  double energy_const_weight = 0.5;   ///< DSO: 0.5
  /// Optimizations whose result moves the newest keyframe by more than this
  /// fraction of the median depth of the points it sees (or rotates it by
  /// more than max_newest_rotation_deg) are rolled back, as are those whose
  /// cost rose or became non-finite.
  double max_newest_jump_depth_fraction = 0.2;
  double max_newest_rotation_deg = 5.0;
  double min_points_fraction = 0.05;  ///< keyframes with fewer of their points visible leave
  double max_brightness_ratio = 0.7;  ///< keyframes whose exp(a) ratio to the newest is below this leave
  /// Ceres threads (Jacobian evaluation, Schur elimination); the own LM is
  /// single-threaded. The tracker owns a core in real-time mode.
  int num_threads = 1;
  Status Validate() const;
};

/// The linear prior of marginalized keyframes on the remaining ones:
/// E(x) = 0.5 dx^T H dx + b^T dx, dx = [Log(T0^-1 T), a - a0, b - b0] per
/// keyframe (8 dims each, in `keyframe_ids` order). T0, (a0, b0) are the
/// keyframes' first-estimate linearization points (Keyframe::pose_lin).
struct MarginalizationPrior {
  std::vector<int> keyframe_ids;
  std::vector<SE3> T0;
  std::vector<AffineLight> light0;
  Eigen::MatrixXd H;
  Eigen::VectorXd b;
  bool empty() const { return keyframe_ids.empty(); }
};

struct OptimizationStats {
  int num_points = 0;
  int num_residuals = 0;
  int num_outliers_removed = 0;   ///< residuals dropped for good (before and after the solve)
  double initial_cost = 0, final_cost = 0;
  int iterations = 0;
  bool rolled_back = false;       ///< the result was rejected, the previous estimate restored
  double solve_ms = 0;
  double solve_cpu_ms = 0;        ///< thread CPU time of the whole Optimize()
  /// Ceres' own breakdown (wall ms; 0 with the own LM): problem
  /// preprocessing, Jacobian and residual evaluation, linear solves.
  double ceres_preprocess_ms = 0, ceres_jacobian_ms = 0, ceres_residual_ms = 0, ceres_linear_ms = 0;
  /// Change of the newest keyframe by the optimization: translation (VO
  /// units, and as a fraction of the median depth of the points it sees),
  /// rotation (deg), and its affine brightness before and after.
  double newest_jump = 0, newest_jump_fraction = 0, newest_rotation_deg = 0;
  AffineLight newest_light_before, newest_light_after;
  double newest_energy_threshold = 0;
};

/// Owns the keyframes of the window and optimizes them.
class Window {
 public:
  explicit Window(const WindowOptions& options) : options_(options) {}
  const WindowOptions& options() const { return options_; }

  std::vector<std::unique_ptr<Keyframe>>& keyframes() { return keyframes_; }
  const std::vector<std::unique_ptr<Keyframe>>& keyframes() const { return keyframes_; }
  const MarginalizationPrior& prior() const { return prior_; }
  Keyframe* newest() { return keyframes_.empty() ? nullptr : keyframes_.back().get(); }
  int num_active_points() const;

  /// Appends a keyframe. The first one also anchors the gauge (a stiff prior
  /// on its pose and brightness).
  void Add(std::unique_ptr<Keyframe> keyframe);
  /// Activates traced immature points of all keyframes (best first, spread
  /// out in the newest keyframe) until the window holds the target count.
  int ActivatePoints(const TracerOptions& tracer);
  /// Runs the bundle adjustment, then drops outlier residuals and points.
  OptimizationStats Optimize();
  /// Keyframes to marginalize by DSO's rules (never the newest two): few
  /// points visible in the newest, large brightness change, else (window
  /// full) the one with the largest distance score. Indices into keyframes().
  std::vector<int> SelectForMarginalization() const;
  /// Marginalizes keyframe `index` with its points into the prior and
  /// removes it; the removed keyframe is returned.
  std::unique_ptr<Keyframe> Marginalize(int index);
  /// Sparse depths of all active points, seen from the newest keyframe.
  std::vector<struct SparseDepthPoint> DepthsInNewest() const;

 private:
  WindowOptions options_;
  std::vector<std::unique_ptr<Keyframe>> keyframes_;
  MarginalizationPrior prior_;
};

}  // namespace tandem::vo
