#include "tandem/vo/window.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <ctime>
#include <limits>
#include <map>

#include <Eigen/Eigenvalues>
#include <ceres/ceres.h>

#include "tandem/vo/coarse_tracker.h"

namespace tandem::vo {

SE3 Keyframe::T_world_cam() const {
  return SE3(Eigen::Quaterniond(pose[6], pose[3], pose[4], pose[5]), Vec3(pose[0], pose[1], pose[2]));
}

void Keyframe::SetPose(const SE3& T) {
  const Eigen::Quaterniond& q = T.quaternion();
  pose = {T.translation().x(), T.translation().y(), T.translation().z(), q.x(), q.y(), q.z(), q.w()};
}

const char* BaSolverName(BaSolver solver) { return solver == BaSolver::kCeres ? "ceres" : "lm"; }

StatusOr<BaSolver> ParseBaSolver(const std::string& name) {
  if (name == "ceres") return BaSolver::kCeres;
  if (name == "lm") return BaSolver::kOwnLm;
  return InvalidArgument("unknown BA solver '" + name + "' (expected ceres or lm)");
}

Status WindowOptions::Validate() const {
  if (max_keyframes < 3 || max_keyframes > 12) return InvalidArgument("window.max_keyframes must lie in [3, 12]");
  if (target_active_points < 50) return InvalidArgument("window.target_active_points must be >= 50");
  if (max_iterations < 1) return InvalidArgument("window.max_iterations must be >= 1");
  if (!(max_solver_time_s > 0)) return InvalidArgument("window.max_solver_time_s must be > 0");
  if (!(huber_threshold > 0)) return InvalidArgument("window.huber_threshold must be > 0");
  if (!(outlier_energy > 0)) return InvalidArgument("window.outlier_energy must be > 0");
  if (!(min_points_fraction >= 0 && min_points_fraction < 1)) return InvalidArgument("window.min_points_fraction must lie in [0, 1)");
  if (!(max_brightness_ratio > 0 && max_brightness_ratio <= 1)) return InvalidArgument("window.max_brightness_ratio must lie in (0, 1]");
  if (num_threads < 1) return InvalidArgument("window.num_threads must be >= 1");
  return Status::Ok();
}

namespace {

constexpr double kAnchorWeight = 1e8;

SE3 PoseFromParams(const double* p) {
  return SE3(Eigen::Quaterniond(p[6], p[3], p[4], p[5]), Vec3(p[0], p[1], p[2]));
}
void PoseToParams(const SE3& T, double* p) {
  const Eigen::Quaterniond& q = T.quaternion();
  p[0] = T.translation().x();
  p[1] = T.translation().y();
  p[2] = T.translation().z();
  p[3] = q.x();
  p[4] = q.y();
  p[5] = q.z();
  p[6] = q.w();
}

/// T_world_cam in 7 ambient numbers (t, q), perturbed on the right:
/// T Exp(delta). The cost functions write the tangent Jacobian into the
/// first six ambient columns (the seventh is zero), so the Plus Jacobian is
/// [I; 0] (the VINS-Mono convention) and Ceres' product with it is exact.
class SE3Manifold : public ceres::Manifold {
 public:
  int AmbientSize() const override { return 7; }
  int TangentSize() const override { return 6; }
  bool Plus(const double* x, const double* delta, double* x_plus_delta) const override {
    PoseToParams(PoseFromParams(x) * SE3::Exp(Eigen::Map<const Vec6>(delta)), x_plus_delta);
    return true;
  }
  bool PlusJacobian(const double*, double* jacobian) const override {
    Eigen::Map<Eigen::Matrix<double, 7, 6, Eigen::RowMajor>> J(jacobian);
    J.setZero();
    J.topRows<6>().setIdentity();
    return true;
  }
  bool Minus(const double* y, const double* x, double* y_minus_x) const override {
    Eigen::Map<Vec6> out(y_minus_x);
    out = (PoseFromParams(x).inverse() * PoseFromParams(y)).Log();
    return true;
  }
  bool MinusJacobian(const double*, double* jacobian) const override {
    Eigen::Map<Eigen::Matrix<double, 6, 7, Eigen::RowMajor>> J(jacobian);
    J.setZero();
    J.leftCols<6>().setIdentity();
    return true;
  }
};

/// How the per-pixel Huber loss reaches the solver.
enum class RobustForm {
  /// Iteratively reweighted: sqrt(hw) w r with the Huber weight hw at the
  /// current estimate (the own LM, which linearizes once per accepted step).
  kIrls,
  /// The residual sign(r) w sqrt(rho(r)) with rho the Huber function, so that
  /// the solver's cost 0.5 |f|^2 is exactly half DSO's energy and its
  /// Gauss-Newton model matches the cost (Ceres' trust-region ratio needs
  /// that). Ceres' own LossFunction would act on the sum over the pattern,
  /// not on each pixel as DSO does, hence the Huber inside the residual.
  kSqrtHuber,
};

/// Photometric residuals of one point's pattern in one target keyframe.
/// Parameters: host pose (7), target pose (7), host light (2), target
/// light (2), inverse depth (1).
///
/// Robustness as DSO: each pattern pixel's residual r carries a gradient
/// weight w (host and target gradients, DSO's outlierTHSumComponent) and a
/// Huber loss rho(r) (r^2 inside, 2k|r| - k^2 outside); DSO's energy of the
/// pattern, sum w^2 rho(r), is what the outlier thresholds refer to.
///
/// First-estimate Jacobians: when `host_lin` / `target_lin` are given (the
/// keyframe's fixed linearization point), the geometric part of the
/// Jacobians is evaluated there; residuals and image gradients always at
/// the current parameters.
class PhotometricCost : public ceres::SizedCostFunction<kPatternSize, 7, 7, 2, 2, 1> {
 public:
  static constexpr double kGradientWeightC = 50.0 * 50.0;

  PhotometricCost(const ActivePoint& p, const Keyframe& host, const Keyframe& target, double huber,
                  double oob_energy, RobustForm form, const double* host_lin, const double* target_lin)
      : point_(p), target_(target), huber_(huber), form_(form), host_lin_(host_lin), target_lin_(target_lin) {
    const PinholeCamera& c = host.pyramid.camera[0];
    ray_ = Vec3((p.u - c.cx) / c.fx, (p.v - c.cy) / c.fy, 1.0);
    exposure_ratio_ = (host.exposure > 0 && target.exposure > 0) ? target.exposure / host.exposure : 1.0;
    // Outside the target image each pixel contributes the same constant,
    // oob_energy over the pattern, and no gradient.
    oob_residual_ = std::sqrt(std::max(0.0, oob_energy) / kPatternSize);
  }

  bool Evaluate(double const* const* params, double* residuals, double** jacobians) const override {
    return EvaluateWithEnergy(params, residuals, jacobians, nullptr);
  }

  /// As Evaluate; `energy` (may be null) receives DSO's energy of the
  /// pattern, or +inf when the point leaves the target image.
  bool EvaluateWithEnergy(double const* const* params, double* residuals, double** jacobians, double* energy) const {
    Mat3 R;
    Vec3 t;
    RelativePose(params[0], params[1], &R, &t);
    const double ah = params[2][0], bh = params[2][1], at = params[3][0], bt = params[3][1];
    const double rho = params[4][0];
    const Vec3 p_h = ray_ / rho;
    const Vec3 p_t = R * p_h + t;
    const PinholeCamera& c = target_.pyramid.camera[0];
    const double Z = p_t.z();
    const double u = c.fx * p_t.x() / Z + c.cx, v = c.fy * p_t.y() / Z + c.cy;
    const int W = c.width, H = c.height;
    const bool inside = rho > 0 && Z > 1e-3 && u > 4 && v > 4 && u < W - 5 && v < H - 5;
    if (!inside) {
      for (int i = 0; i < kPatternSize; ++i) residuals[i] = oob_residual_;
      if (energy) *energy = std::numeric_limits<double>::infinity();
      constexpr int kBlockSizes[5] = {7, 7, 2, 2, 1};
      if (jacobians)
        for (int k = 0; k < 5; ++k)
          if (jacobians[k]) std::fill(jacobians[k], jacobians[k] + kPatternSize * kBlockSizes[k], 0.0);
      return true;
    }
    const double alpha = std::exp(at - ah) * exposure_ratio_;
    // The geometric Jacobian is taken at the point's centre and shared by
    // the pattern (as DSO does): du/d(host pose), du/d(target pose), du/drho.
    Eigen::Matrix<double, 2, 6> du_dh, du_dt;
    Eigen::Vector2d du_drho;
    if (jacobians) {
      Mat3 R_lin = R;
      Vec3 t_lin = t;
      if (host_lin_ || target_lin_)
        RelativePose(host_lin_ ? host_lin_ : params[0], target_lin_ ? target_lin_ : params[1], &R_lin, &t_lin);
      Vec3 q = R_lin * p_h + t_lin;
      if (!(q.z() > 1e-3)) {  // the linearization point sees it behind: use the current one
        R_lin = R;
        q = p_t;
      }
      Eigen::Matrix<double, 2, 3> du_dp;
      du_dp << c.fx / q.z(), 0, -c.fx * q.x() / (q.z() * q.z()), 0, c.fy / q.z(), -c.fy * q.y() / (q.z() * q.z());
      Eigen::Matrix<double, 3, 6> dp_dh, dp_dt;
      dp_dt << -Mat3::Identity(), Hat(q);
      dp_dh << R_lin, -R_lin * Hat(p_h);
      du_dh = du_dp * dp_dh;
      du_dt = du_dp * dp_dt;
      du_drho = du_dp * (R_lin * (-ray_ / (rho * rho)));
    }
    double e_sum = 0;
    for (int i = 0; i < kPatternSize; ++i) {
      const Sample3 s = SampleWithGradient(target_.pyramid, 0, float(u + kPattern[i][0]), float(v + kPattern[i][1]));
      const double hc = point_.color[i] - bh;
      const double r = s.value - alpha * hc - bt;
      const double w_target = std::sqrt(kGradientWeightC / (kGradientWeightC + double(s.gx) * s.gx + double(s.gy) * s.gy));
      const double w = 0.5 * (w_target + point_.weight[i]);
      const double ar = std::abs(r);
      const double hw = ar < huber_ ? 1.0 : huber_ / ar;
      const double e = w * w * hw * (2 - hw) * r * r;
      e_sum += e;
      double sw;  // d(residual)/dr
      if (form_ == RobustForm::kIrls) {
        sw = w * std::sqrt(hw);
        residuals[i] = sw * r;
      } else if (ar < huber_) {
        sw = w;
        residuals[i] = w * r;
      } else {
        const double root = std::sqrt(2 * huber_ * ar - huber_ * huber_);
        residuals[i] = (r < 0 ? -w : w) * root;
        sw = w * huber_ / root;
      }
      if (!jacobians) continue;
      const double gx = sw * s.gx, gy = sw * s.gy;
      if (jacobians[0]) {
        Eigen::Map<Eigen::Matrix<double, 1, 7>> J(jacobians[0] + 7 * i);
        J.head<6>() = gx * du_dh.row(0) + gy * du_dh.row(1);
        J[6] = 0;
      }
      if (jacobians[1]) {
        Eigen::Map<Eigen::Matrix<double, 1, 7>> J(jacobians[1] + 7 * i);
        J.head<6>() = gx * du_dt.row(0) + gy * du_dt.row(1);
        J[6] = 0;
      }
      if (jacobians[2]) {
        jacobians[2][2 * i] = sw * alpha * hc;
        jacobians[2][2 * i + 1] = sw * alpha;
      }
      if (jacobians[3]) {
        jacobians[3][2 * i] = -sw * alpha * hc;
        jacobians[3][2 * i + 1] = -sw;
      }
      if (jacobians[4]) jacobians[4][i] = gx * du_drho[0] + gy * du_drho[1];
    }
    if (energy) *energy = e_sum;
    return true;
  }

 private:
  /// T_target_host = T_world_target^-1 T_world_host from two 7-number poses.
  static void RelativePose(const double* host, const double* target, Mat3* R, Vec3* t) {
    const Eigen::Quaterniond q_wh = Eigen::Map<const Eigen::Quaterniond>(host + 3).normalized();
    const Eigen::Quaterniond q_wt = Eigen::Map<const Eigen::Quaterniond>(target + 3).normalized();
    const Mat3 R_wt_T = q_wt.toRotationMatrix().transpose();
    *R = R_wt_T * q_wh.toRotationMatrix();
    *t = R_wt_T * (Eigen::Map<const Vec3>(host) - Eigen::Map<const Vec3>(target));
  }

  const ActivePoint& point_;
  const Keyframe& target_;
  double huber_;
  RobustForm form_;
  const double* host_lin_;
  const double* target_lin_;
  double oob_residual_ = 0;
  Vec3 ray_;
  double exposure_ratio_ = 1.0;
};

/// The marginalization prior as a Ceres cost on the poses and affine
/// parameters of its keyframes: r = S^1/2 V^T dx + S^-1/2 V^T b with
/// H = V S V^T, so 0.5 |r|^2 = 0.5 dx^T H dx + b^T dx + const. Its
/// linearization point (the keyframes' T0, a0, b0) is fixed; the Jacobian
/// of dx = Log(T0^-1 T) with respect to the right perturbation is taken as
/// the identity (dx stays small).
class PriorCost : public ceres::CostFunction {
 public:
  explicit PriorCost(const MarginalizationPrior& prior) : prior_(prior) {
    const int n = int(prior.b.size());
    Eigen::SelfAdjointEigenSolver<Eigen::MatrixXd> es(0.5 * (prior.H + prior.H.transpose()));
    const Eigen::VectorXd s = es.eigenvalues();
    const double eps = std::max(1e-8, 1e-12 * s.maxCoeff());
    std::vector<int> keep;
    for (int i = 0; i < n; ++i)
      if (s[i] > eps) keep.push_back(i);
    J_.resize(int(keep.size()), n);
    r0_.resize(int(keep.size()));
    for (size_t k = 0; k < keep.size(); ++k) {
      const int i = keep[k];
      J_.row(int(k)) = std::sqrt(s[i]) * es.eigenvectors().col(i).transpose();
      r0_[int(k)] = es.eigenvectors().col(i).dot(prior.b) / std::sqrt(s[i]);
    }
    set_num_residuals(int(keep.size()));
    for (size_t k = 0; k < prior.keyframe_ids.size(); ++k) {
      mutable_parameter_block_sizes()->push_back(7);
      mutable_parameter_block_sizes()->push_back(2);
    }
  }
  bool Evaluate(double const* const* params, double* residuals, double** jacobians) const override {
    const int nk = int(prior_.keyframe_ids.size());
    Eigen::VectorXd dx(8 * nk);
    for (int k = 0; k < nk; ++k) {
      dx.segment<6>(8 * k) = (prior_.T0[k].inverse() * PoseFromParams(params[2 * k])).Log();
      dx[8 * k + 6] = params[2 * k + 1][0] - prior_.light0[k].a;
      dx[8 * k + 7] = params[2 * k + 1][1] - prior_.light0[k].b;
    }
    const int m = num_residuals();
    Eigen::Map<Eigen::VectorXd>(residuals, m) = J_ * dx + r0_;
    if (!jacobians) return true;
    for (int k = 0; k < nk; ++k) {
      if (jacobians[2 * k]) {
        Eigen::Map<Eigen::Matrix<double, Eigen::Dynamic, 7, Eigen::RowMajor>> J(jacobians[2 * k], m, 7);
        J.leftCols<6>() = J_.middleCols<6>(8 * k);
        J.col(6).setZero();
      }
      if (jacobians[2 * k + 1]) {
        Eigen::Map<Eigen::Matrix<double, Eigen::Dynamic, 2, Eigen::RowMajor>> J(jacobians[2 * k + 1], m, 2);
        J = J_.middleCols<2>(8 * k + 6);
      }
    }
    return true;
  }

 private:
  const MarginalizationPrior& prior_;
  Eigen::MatrixXd J_;
  Eigen::VectorXd r0_;
};

const double* LinPose(const Keyframe& kf) { return kf.has_linearization_point ? kf.pose_lin.data() : nullptr; }

bool ProjectsInto(const ActivePoint& p, const Keyframe& host, const Keyframe& target, const SE3& T_th,
                  Eigen::Vector2d* uv, double* depth) {
  const PinholeCamera& c = host.pyramid.camera[0];
  const Vec3 ph((p.u - c.cx) / c.fx / p.idepth, (p.v - c.cy) / c.fy / p.idepth, 1.0 / p.idepth);
  const Vec3 pt = T_th * ph;
  if (pt.z() <= 1e-3) return false;
  *uv = c.Project(pt);
  *depth = pt.z();
  return uv->x() > 4 && uv->y() > 4 && uv->x() < c.width - 5 && uv->y() < c.height - 5;
}

}  // namespace

int Window::num_active_points() const {
  int n = 0;
  for (const auto& kf : keyframes_) n += int(kf->points.size());
  return n;
}

void Window::Add(std::unique_ptr<Keyframe> kf) {
  if (keyframes_.empty() && prior_.empty()) {
    // Gauge anchor: the first keyframe's pose and brightness, kept by a stiff prior
    // that marginalization carries over to the remaining keyframes.
    prior_.keyframe_ids = {kf->id};
    prior_.T0 = {kf->T_world_cam()};
    prior_.light0 = {kf->affine()};
    prior_.H = Eigen::MatrixXd::Identity(8, 8) * kAnchorWeight;
    prior_.b = Eigen::VectorXd::Zero(8);
    kf->has_linearization_point = true;
    kf->pose_lin = kf->pose;
    kf->light_lin = kf->light;
  }
  keyframes_.push_back(std::move(kf));
}

int Window::ActivatePoints(const TracerOptions& tracer) {
  if (keyframes_.empty()) return 0;
  const int want = options_.target_active_points - num_active_points();
  if (want <= 0) return 0;
  const Keyframe& newest = *keyframes_.back();
  const PinholeCamera& c = newest.pyramid.camera[0];
  struct Candidate {
    Keyframe* kf;
    size_t index;
    float score;
    Eigen::Vector2d uv;  // in the newest keyframe
  };
  std::vector<Candidate> cands;
  for (auto& kf : keyframes_) {
    const SE3 T_nh = newest.T_world_cam().inverse() * kf->T_world_cam();
    for (size_t i = 0; i < kf->immature.size(); ++i) {
      const ImmaturePoint& ip = kf->immature[i];
      if (!ip.CanActivate(tracer)) continue;
      ActivePoint tmp;
      tmp.u = ip.u;
      tmp.v = ip.v;
      tmp.idepth = ip.idepth();
      Eigen::Vector2d uv;
      double d;
      if (kf.get() != &newest && !ProjectsInto(tmp, *kf, newest, T_nh, &uv, &d)) continue;
      if (kf.get() == &newest) uv = {ip.u, ip.v};
      cands.push_back({kf.get(), i, ip.interval_px, uv});
    }
  }
  std::sort(cands.begin(), cands.end(), [](const Candidate& a, const Candidate& b) { return a.score < b.score; });
  // At most one point per cell of the newest keyframe, so that new points
  // fill gaps. The cell starts at the size that spreads the target evenly
  // over the image; texture is not even, so while the target is not met
  // the cells shrink (as DSO lowers its minimum point distance), down to
  // 4 px.
  std::vector<Eigen::Vector2d> occupants;
  for (const SparseDepthPoint& p : DepthsInNewest()) occupants.emplace_back(p.u, p.v);
  int added = 0;
  for (int cell = std::max(4, int(std::sqrt(double(c.width) * c.height / options_.target_active_points)));
       added < want; cell = std::max(4, cell * 3 / 4)) {
    const int cw = c.width / cell + 1, ch = c.height / cell + 1;
    auto cell_of = [&](const Eigen::Vector2d& uv) {
      const int x = int(uv.x()) / cell, y = int(uv.y()) / cell;
      return (x < 0 || y < 0 || x >= cw || y >= ch) ? -1 : y * cw + x;
    };
    std::vector<uint8_t> occupied(size_t(cw) * ch, 0);
    for (const Eigen::Vector2d& uv : occupants)
      if (cell_of(uv) >= 0) occupied[size_t(cell_of(uv))] = 1;
    for (const Candidate& cd : cands) {
      if (added >= want) break;
      ImmaturePoint& ip = cd.kf->immature[cd.index];
      const int k = cell_of(cd.uv);
      if (ip.status == TraceStatus::kOutlier || k < 0 || occupied[size_t(k)]) continue;
      occupied[size_t(k)] = 1;
      occupants.push_back(cd.uv);
      ActivePoint ap;
      ap.u = ip.u;
      ap.v = ip.v;
      ap.color = ip.color;
      ap.weight = ip.weight;
      ap.idepth = std::max(1e-3f, ip.idepth());
      cd.kf->points.push_back(ap);
      ip.status = TraceStatus::kOutlier;  // consumed
      ++added;
    }
    if (cell == 4) break;
  }
  for (auto& kf : keyframes_) {
    auto& im = kf->immature;
    im.erase(std::remove_if(im.begin(), im.end(),
                            [](const ImmaturePoint& p) {
                              return p.status == TraceStatus::kOutlier || p.status == TraceStatus::kOutOfBounds;
                            }),
             im.end());
  }
  return added;
}

namespace {

double ThreadCpuMs() {
  timespec ts{};
  clock_gettime(CLOCK_THREAD_CPUTIME_ID, &ts);
  return 1e3 * double(ts.tv_sec) + 1e-6 * double(ts.tv_nsec);
}

bool IsOutlierTarget(const ActivePoint& p, int target_id) {
  return std::find(p.outlier_targets.begin(), p.outlier_targets.end(), target_id) != p.outlier_targets.end();
}

/// DSO's frameEnergyTH from the energies of the residuals in a keyframe.
double EnergyThreshold(std::vector<double> energies, const WindowOptions& o) {
  if (energies.empty()) return o.outlier_energy;
  const size_t nth = std::min(energies.size() - 1, size_t(o.energy_quantile * double(energies.size())));
  std::nth_element(energies.begin(), energies.begin() + nth, energies.end());
  const double root = o.energy_const_weight * o.energy_const +
                      (1 - o.energy_const_weight) * o.energy_quantile_factor * std::sqrt(energies[nth]);
  return std::min(o.outlier_energy, root * root);
}

}  // namespace

OptimizationStats Window::Optimize() {
  OptimizationStats st;
  if (keyframes_.size() < 2) return st;
  const auto t0 = std::chrono::steady_clock::now();
  const double cpu0 = ThreadCpuMs();
  Keyframe& newest = *keyframes_.back();
  const Keyframe& previous = *keyframes_[keyframes_.size() - 2];
  const SE3 T_newest_before = newest.T_world_cam();
  double median_depth = 1.0;
  {
    std::vector<float> depths;
    for (const SparseDepthPoint& p : DepthsInNewest()) depths.push_back(p.depth);
    if (!depths.empty()) {
      std::nth_element(depths.begin(), depths.begin() + depths.size() / 2, depths.end());
      median_depth = depths[depths.size() / 2];
    }
  }
  st.newest_light_before = newest.affine();
  // The newest keyframe starts with its predecessor's threshold (DSO) and
  // gets its own from its residuals after the solve.
  const bool newest_fresh = newest.energy_threshold <= 0;
  if (newest_fresh) newest.energy_threshold = previous.energy_threshold > 0 ? previous.energy_threshold : options_.outlier_energy;

  // Snapshot of every parameter, for the rollback.
  std::vector<std::array<double, 7>> pose0;
  std::vector<std::array<double, 2>> light0;
  std::vector<std::vector<double>> idepth0;
  for (auto& kf : keyframes_) {
    pose0.push_back(kf->pose);
    light0.push_back(kf->light);
    idepth0.emplace_back();
    for (const ActivePoint& p : kf->points) idepth0.back().push_back(p.idepth);
  }

  // The residual set of this optimization. Residuals far above their
  // threshold at the start are left out (judged again after the solve);
  // during the iterations a residual above it contributes its threshold and
  // no gradient (DSO's per-iteration deactivation).
  struct Res {
    std::unique_ptr<PhotometricCost> cost;
    ActivePoint* point;
    Keyframe* host;
    Keyframe* target;
    int host_slot, target_slot;
    double threshold;
    double energy = 0;
    bool use = false;
  };
  std::map<const Keyframe*, int> slot;
  for (size_t k = 0; k < keyframes_.size(); ++k) slot[keyframes_[k].get()] = int(k);
  const bool use_ceres = options_.solver == BaSolver::kCeres;
  const RobustForm form = use_ceres ? RobustForm::kSqrtHuber : RobustForm::kIrls;
  std::vector<Res> residuals;
  auto evaluate = [](const Res& r, double* res, double** jac, double* energy) {
    const double* params[5] = {r.host->pose.data(), r.target->pose.data(), r.host->light.data(),
                               r.target->light.data(), &r.point->idepth};
    r.cost->EvaluateWithEnergy(params, res, jac, energy);
  };
  // Points with residuals, each with the range of its residuals in `residuals`.
  struct PointBlock {
    ActivePoint* point;
    size_t begin, end;
  };
  std::vector<PointBlock> blocks;
  for (auto& host : keyframes_) {
    for (ActivePoint& p : host->points) {
      const size_t begin = residuals.size();
      bool any = false;
      for (auto& target : keyframes_) {
        if (target == host || IsOutlierTarget(p, target->id)) continue;
        const SE3 T_th = target->T_world_cam().inverse() * host->T_world_cam();
        Eigen::Vector2d uv;
        double d;
        if (!ProjectsInto(p, *host, *target, T_th, &uv, &d)) continue;
        const double threshold = std::max(host->energy_threshold, target->energy_threshold);
        Res r{std::make_unique<PhotometricCost>(p, *host, *target, options_.huber_threshold, threshold, form,
                                                LinPose(*host), LinPose(*target)),
              &p, host.get(), target.get(), slot.at(host.get()), slot.at(target.get()), threshold};
        double res[kPatternSize];
        evaluate(r, res, nullptr, &r.energy);
        r.use = std::isfinite(r.energy) && r.energy < 2.0 * r.threshold;
        any = any || r.use;
        residuals.push_back(std::move(r));
      }
      if (any) {
        blocks.push_back({&p, begin, residuals.size()});
        ++st.num_points;
      }
    }
  }
  st.num_residuals = int(residuals.size());

  if (use_ceres) {
    // One residual block per (point, target keyframe); the inverse depths
    // form elimination group 0, poses and affine parameters group 1.
    ceres::Problem::Options po;
    po.cost_function_ownership = ceres::DO_NOT_TAKE_OWNERSHIP;
    po.manifold_ownership = ceres::DO_NOT_TAKE_OWNERSHIP;
    po.enable_fast_removal = false;
    po.disable_all_safety_checks = true;
    ceres::Problem problem(po);
    SE3Manifold manifold;
    auto ordering = std::make_shared<ceres::ParameterBlockOrdering>();
    // The parameters live in one array for the solve: Ceres orders the
    // blocks of a group by address, so this keeps the elimination order (and
    // the floating-point sums) the same from run to run.
    const size_t nkf = keyframes_.size();
    std::vector<double> x(9 * nkf + blocks.size());
    auto pose_of = [&](size_t k) { return x.data() + 7 * k; };
    auto light_of = [&](size_t k) { return x.data() + 7 * nkf + 2 * k; };
    auto idepth_of = [&](size_t b) { return x.data() + 9 * nkf + b; };
    for (size_t k = 0; k < nkf; ++k) {
      std::copy(keyframes_[k]->pose.begin(), keyframes_[k]->pose.end(), pose_of(k));
      std::copy(keyframes_[k]->light.begin(), keyframes_[k]->light.end(), light_of(k));
      problem.AddParameterBlock(pose_of(k), 7, &manifold);
      problem.AddParameterBlock(light_of(k), 2);
      ordering->AddElementToGroup(pose_of(k), 1);
      ordering->AddElementToGroup(light_of(k), 1);
    }
    for (size_t b = 0; b < blocks.size(); ++b) {
      const PointBlock& pb = blocks[b];
      *idepth_of(b) = pb.point->idepth;
      problem.AddParameterBlock(idepth_of(b), 1);
      problem.SetParameterLowerBound(idepth_of(b), 0, 1e-4);
      ordering->AddElementToGroup(idepth_of(b), 0);
      for (size_t i = pb.begin; i < pb.end; ++i) {
        const Res& r = residuals[i];
        if (!r.use) continue;
        problem.AddResidualBlock(r.cost.get(), nullptr, pose_of(r.host_slot), pose_of(r.target_slot),
                                 light_of(r.host_slot), light_of(r.target_slot), idepth_of(b));
      }
    }
    std::unique_ptr<PriorCost> prior_cost;
    if (!prior_.empty()) {
      std::vector<double*> prior_blocks;
      for (int id : prior_.keyframe_ids)
        for (size_t k = 0; k < nkf; ++k)
          if (keyframes_[k]->id == id) {
            prior_blocks.push_back(pose_of(k));
            prior_blocks.push_back(light_of(k));
          }
      prior_cost = std::make_unique<PriorCost>(prior_);
      problem.AddResidualBlock(prior_cost.get(), nullptr, prior_blocks);
    }
    ceres::Solver::Options so;
    so.linear_solver_type = options_.ceres_sparse_schur ? ceres::SPARSE_SCHUR : ceres::DENSE_SCHUR;
    so.linear_solver_ordering = ordering;
    so.max_num_iterations = options_.max_iterations;
    if (options_.use_time_limit) so.max_solver_time_in_seconds = options_.max_solver_time_s;
    so.function_tolerance = 1e-4;
    // Damping as the own LM: lambda = 1 / radius starts at 1e-2 and stays
    // >= 1e-3 (less lets the steps drift along the scale null space).
    so.initial_trust_region_radius = 1e2;
    so.max_trust_region_radius = 1e3;
    so.num_threads = options_.num_threads;
    // With bounds (idepth > 0) Ceres follows each trust-region step with a
    // projected line search that evaluates Jacobians again (2x the cost per
    // iteration); the steps are projected onto the bounds without it too.
    so.max_num_line_search_step_size_iterations = 0;
    so.minimizer_progress_to_stdout = false;
    so.logging_type = ceres::SILENT;
    ceres::Solver::Summary summary;
    ceres::Solve(so, &problem, &summary);
    for (size_t k = 0; k < nkf; ++k) {
      std::copy(pose_of(k), pose_of(k) + 7, keyframes_[k]->pose.begin());
      std::copy(light_of(k), light_of(k) + 2, keyframes_[k]->light.begin());
    }
    for (size_t b = 0; b < blocks.size(); ++b) blocks[b].point->idepth = *idepth_of(b);
    st.initial_cost = summary.initial_cost;
    st.final_cost = summary.IsSolutionUsable() ? summary.final_cost : std::numeric_limits<double>::infinity();
    st.iterations = summary.num_successful_steps + summary.num_unsuccessful_steps;
    st.ceres_preprocess_ms = 1e3 * summary.preprocessor_time_in_seconds;
    st.ceres_jacobian_ms = 1e3 * summary.jacobian_evaluation_time_in_seconds;
    st.ceres_residual_ms = 1e3 * summary.residual_evaluation_time_in_seconds;
    st.ceres_linear_ms = 1e3 * summary.linear_solver_time_in_seconds;
  } else {
    // Levenberg-Marquardt on [per keyframe: pose tangent (right), a, b] and
    // the inverse depths, the latter eliminated by the Schur complement.
    const int nf = int(keyframes_.size());
    const int n = 8 * nf;
    std::vector<int> prior_slot;
    for (int id : prior_.keyframe_ids)
      for (int k = 0; k < nf; ++k)
        if (keyframes_[k]->id == id) prior_slot.push_back(k);
    // Prior state: dx from its linearisation point, energy 0.5 dx'H dx + b'dx.
    auto prior_dx = [&]() {
      Eigen::VectorXd dx(8 * prior_slot.size());
      for (size_t k = 0; k < prior_slot.size(); ++k) {
        const Keyframe& kf = *keyframes_[prior_slot[k]];
        dx.segment<6>(8 * k) = (prior_.T0[k].inverse() * kf.T_world_cam()).Log();
        dx[8 * k + 6] = kf.light[0] - prior_.light0[k].a;
        dx[8 * k + 7] = kf.light[1] - prior_.light0[k].b;
      }
      return dx;
    };
    auto total_energy = [&]() {
      double e = 0;
      double res[kPatternSize];
      for (const PointBlock& pb : blocks)
        for (size_t i = pb.begin; i < pb.end; ++i) {
          const Res& r = residuals[i];
          if (!r.use) continue;
          double en;
          evaluate(r, res, nullptr, &en);
          e += 0.5 * std::min(en, r.threshold);
        }
      if (!prior_.empty()) {
        const Eigen::VectorXd dx = prior_dx();
        e += 0.5 * dx.dot(prior_.H * dx) + prior_.b.dot(dx);
      }
      return e;
    };
    struct PointSystem {
      double Hpp = 0, bp = 0;
      Eigen::Matrix<double, Eigen::Dynamic, 1> Hfp;  // n
    };
    std::vector<PointSystem> point_sys(blocks.size());
    Eigen::MatrixXd Hff(n, n);
    Eigen::VectorXd bf(n);
    auto linearize = [&]() {
      Hff.setZero();
      bf.setZero();
      double res[kPatternSize];
      Eigen::Matrix<double, kPatternSize, 7, Eigen::RowMajor> Jh, Jt;
      Eigen::Matrix<double, kPatternSize, 2, Eigen::RowMajor> Lh, Lt;
      Eigen::Matrix<double, kPatternSize, 1> Jr;
      double* jac[5] = {Jh.data(), Jt.data(), Lh.data(), Lt.data(), Jr.data()};
      Eigen::Matrix<double, kPatternSize, 8> Fh, Ft;
      for (size_t b = 0; b < blocks.size(); ++b) {
        PointSystem& ps = point_sys[b];
        ps.Hpp = ps.bp = 0;
        ps.Hfp = Eigen::VectorXd::Zero(n);
        for (size_t i = blocks[b].begin; i < blocks[b].end; ++i) {
          const Res& r = residuals[i];
          if (!r.use) continue;
          double en;
          evaluate(r, res, jac, &en);
          if (!(en <= r.threshold)) continue;
          const Eigen::Map<const Eigen::Matrix<double, kPatternSize, 1>> rv(res);
          Fh << Jh.leftCols<6>(), Lh;
          Ft << Jt.leftCols<6>(), Lt;
          const int h = 8 * r.host_slot, t = 8 * r.target_slot;
          Hff.block<8, 8>(h, h).noalias() += Fh.transpose() * Fh;
          Hff.block<8, 8>(h, t).noalias() += Fh.transpose() * Ft;
          Hff.block<8, 8>(t, h).noalias() += Ft.transpose() * Fh;
          Hff.block<8, 8>(t, t).noalias() += Ft.transpose() * Ft;
          bf.segment<8>(h).noalias() += Fh.transpose() * rv;
          bf.segment<8>(t).noalias() += Ft.transpose() * rv;
          ps.Hfp.segment<8>(h).noalias() += Fh.transpose() * Jr;
          ps.Hfp.segment<8>(t).noalias() += Ft.transpose() * Jr;
          ps.Hpp += Jr.squaredNorm();
          ps.bp += Jr.dot(rv);
        }
      }
      if (!prior_.empty()) {
        const Eigen::VectorXd g = prior_.H * prior_dx() + prior_.b;
        for (size_t k = 0; k < prior_slot.size(); ++k) {
          bf.segment<8>(8 * prior_slot[k]) += g.segment<8>(8 * k);
          for (size_t l = 0; l < prior_slot.size(); ++l)
            Hff.block<8, 8>(8 * prior_slot[k], 8 * prior_slot[l]) += prior_.H.block<8, 8>(8 * k, 8 * l);
        }
      }
    };
    auto apply = [&](const Eigen::VectorXd& dxf, const std::vector<double>& dp) {
      for (int k = 0; k < nf; ++k) {
        Keyframe& kf = *keyframes_[k];
        kf.SetPose(kf.T_world_cam() * SE3::Exp(dxf.segment<6>(8 * k)));
        kf.light[0] += dxf[8 * k + 6];
        kf.light[1] += dxf[8 * k + 7];
      }
      for (size_t b = 0; b < blocks.size(); ++b) blocks[b].point->idepth = std::max(1e-4, blocks[b].point->idepth + dp[b]);
    };
    const double time_limit_ms = options_.use_time_limit ? 1e3 * options_.max_solver_time_s : 1e30;
    double energy = total_energy();
    st.initial_cost = energy;
    double lambda = 1e-2;
    bool relinearize = true;
    std::vector<double> dp(blocks.size());
    for (int it = 0; it < options_.max_iterations; ++it) {
      if (std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count() > time_limit_ms) break;
      if (relinearize) linearize();
      // Damped Schur complement onto the keyframe variables.
      Eigen::MatrixXd A = Hff;
      Eigen::VectorXd g = bf;
      for (int i = 0; i < n; ++i) A(i, i) = A(i, i) * (1 + lambda) + 1e-9;
      for (size_t b = 0; b < blocks.size(); ++b) {
        const PointSystem& ps = point_sys[b];
        if (ps.Hpp <= 0) continue;
        const double inv = 1.0 / (ps.Hpp * (1 + lambda) + 1e-12);
        // Only the (at most nf) 8-blocks that the point touches are non-zero.
        std::vector<int> touched;
        for (int k = 0; k < nf; ++k)
          if (ps.Hfp.segment<8>(8 * k).squaredNorm() > 0) touched.push_back(k);
        for (int k : touched) {
          g.segment<8>(8 * k) -= ps.Hfp.segment<8>(8 * k) * (ps.bp * inv);
          for (int l : touched)
            A.block<8, 8>(8 * k, 8 * l).noalias() -= ps.Hfp.segment<8>(8 * k) * ps.Hfp.segment<8>(8 * l).transpose() * inv;
        }
      }
      const Eigen::VectorXd dxf = -A.ldlt().solve(g);
      if (!dxf.allFinite()) break;
      for (size_t b = 0; b < blocks.size(); ++b) {
        const PointSystem& ps = point_sys[b];
        dp[b] = ps.Hpp > 0 ? -(ps.bp + ps.Hfp.dot(dxf)) / (ps.Hpp * (1 + lambda) + 1e-12) : 0.0;
      }
      // Trial step; undone when the energy does not decrease.
      std::vector<std::array<double, 7>> pose_prev;
      std::vector<std::array<double, 2>> light_prev;
      std::vector<double> idepth_prev;
      for (auto& kf : keyframes_) {
        pose_prev.push_back(kf->pose);
        light_prev.push_back(kf->light);
      }
      for (const PointBlock& pb : blocks) idepth_prev.push_back(pb.point->idepth);
      apply(dxf, dp);
      const double e_new = total_energy();
      ++st.iterations;
        if (std::isfinite(e_new) && e_new < energy) {
        const double decrease = (energy - e_new) / std::max(energy, 1e-12);
        energy = e_new;
        lambda = std::max(1e-3, lambda * 0.5);
        relinearize = true;
        if (decrease < 1e-4) break;
      } else {
        for (int k = 0; k < nf; ++k) {
          keyframes_[k]->pose = pose_prev[k];
          keyframes_[k]->light = light_prev[k];
        }
        for (size_t b = 0; b < blocks.size(); ++b) blocks[b].point->idepth = idepth_prev[b];
        lambda *= 8;
        relinearize = false;
        if (lambda > 1e4) break;
      }
    }
    st.final_cost = energy;
  }

  // Plausibility of the result; otherwise the previous estimate is restored.
  const SE3 T_newest_after = newest.T_world_cam();
  st.newest_jump = (T_newest_after.translation() - T_newest_before.translation()).norm();
  st.newest_jump_fraction = st.newest_jump / std::max(median_depth, 1e-9);
  st.newest_rotation_deg = RotationAngle(T_newest_before.inverse() * T_newest_after) * 180.0 / M_PI;
  bool finite = std::isfinite(st.final_cost);
  for (auto& kf : keyframes_)
    for (double v : kf->pose) finite = finite && std::isfinite(v);
  if (!finite || !(st.final_cost <= st.initial_cost) ||
      st.newest_jump_fraction > options_.max_newest_jump_depth_fraction ||
      st.newest_rotation_deg > options_.max_newest_rotation_deg) {
    st.rolled_back = true;
    for (size_t k = 0; k < keyframes_.size(); ++k) {
      keyframes_[k]->pose = pose0[k];
      keyframes_[k]->light = light0[k];
      for (size_t i = 0; i < keyframes_[k]->points.size(); ++i) keyframes_[k]->points[i].idepth = idepth0[k][i];
    }
  }
  st.newest_light_after = newest.affine();

  // Energies at the final estimate; the newest keyframe's threshold from them.
  std::vector<double> newest_energies;
  for (Res& r : residuals) {
    double res[kPatternSize];
    evaluate(r, res, nullptr, &r.energy);
    if (newest_fresh && r.target == &newest && std::isfinite(r.energy)) newest_energies.push_back(r.energy);
  }
  if (newest_fresh) newest.energy_threshold = EnergyThreshold(newest_energies, options_);
  st.newest_energy_threshold = newest.energy_threshold;
  // Outliers are dropped for good; then points without residuals.
  for (auto& kf : keyframes_)
    for (ActivePoint& p : kf->points) p.num_good_residuals = 0;
  for (const Res& r : residuals) {
    if (!(r.energy <= std::max(r.host->energy_threshold, r.target->energy_threshold))) {
      r.point->outlier_targets.push_back(r.target->id);
      ++st.num_outliers_removed;
    } else {
      r.point->num_good_residuals++;
    }
  }
  for (auto& kf : keyframes_) {
    auto& pts = kf->points;
    pts.erase(std::remove_if(pts.begin(), pts.end(),
                             [&](const ActivePoint& p) {
                               return !(p.idepth > 1e-4) || !std::isfinite(p.idepth) || p.num_good_residuals == 0;
                             }),
              pts.end());
  }
  st.solve_ms = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
  st.solve_cpu_ms = ThreadCpuMs() - cpu0;
  return st;
}

std::vector<int> Window::SelectForMarginalization() const {
  std::vector<int> out;
  const int n = int(keyframes_.size());
  if (n < 3) return out;
  const Keyframe& newest = *keyframes_.back();
  const SE3 T_nw = newest.T_world_cam().inverse();
  // The point and brightness rules only once the window has some depth to
  // spare (DSO's windows are always full of points; ours start small).
  for (int i = 0; i + 2 < n && n > 4; ++i) {
    const Keyframe& kf = *keyframes_[i];
    const SE3 T_nh = T_nw * kf.T_world_cam();
    int visible = 0;
    for (const ActivePoint& p : kf.points) {
      Eigen::Vector2d uv;
      double d;
      if (ProjectsInto(p, kf, newest, T_nh, &uv, &d)) ++visible;
    }
    const double frac = kf.points.empty() ? 0.0 : double(visible) / kf.points.size();
    const double ratio = std::exp(-std::abs(newest.light[0] - kf.light[0]));
    // Never shrink the window below four keyframes by these rules.
    if ((frac < options_.min_points_fraction || ratio < options_.max_brightness_ratio) && n - int(out.size()) > 4)
      out.push_back(i);
  }
  if (n - int(out.size()) > options_.max_keyframes - 1) {
    // DSO's distance score: far from the newest, close to the others.
    double best = -1;
    int best_i = -1;
    for (int i = 0; i + 2 < n; ++i) {
      if (std::find(out.begin(), out.end(), i) != out.end()) continue;
      const Vec3 ci = keyframes_[i]->T_world_cam().translation();
      double s = 0;
      for (int j = 0; j + 1 < n; ++j) {
        if (j == i) continue;
        s += 1.0 / ((ci - keyframes_[j]->T_world_cam().translation()).norm() + 1e-5);
      }
      s *= std::sqrt((ci - newest.T_world_cam().translation()).norm());
      if (s > best) {
        best = s;
        best_i = i;
      }
    }
    if (best_i >= 0) out.push_back(best_i);
  }
  std::sort(out.begin(), out.end());
  return out;
}

std::unique_ptr<Keyframe> Window::Marginalize(int index) {
  Keyframe* m = keyframes_[index].get();
  // Variable layout: 8 per keyframe (pose tangent, a, b), the marginalized one included.
  std::map<int, int> slot;
  for (size_t i = 0; i < keyframes_.size(); ++i) slot[keyframes_[i]->id] = int(i);
  const int nf = int(keyframes_.size());
  Eigen::MatrixXd H = Eigen::MatrixXd::Zero(8 * nf, 8 * nf);
  Eigen::VectorXd b = Eigen::VectorXd::Zero(8 * nf);
  // Existing prior, its gradient moved to the current estimate.
  if (!prior_.empty()) {
    const int np = int(prior_.keyframe_ids.size());
    Eigen::VectorXd dx(8 * np);
    for (int k = 0; k < np; ++k) {
      const Keyframe* kf = keyframes_[slot.at(prior_.keyframe_ids[k])].get();
      dx.segment<6>(8 * k) = (prior_.T0[k].inverse() * kf->T_world_cam()).Log();
      dx[8 * k + 6] = kf->light[0] - prior_.light0[k].a;
      dx[8 * k + 7] = kf->light[1] - prior_.light0[k].b;
    }
    const Eigen::VectorXd g = prior_.b + prior_.H * dx;
    for (int k = 0; k < np; ++k) {
      const int sk = slot.at(prior_.keyframe_ids[k]);
      b.segment<8>(8 * sk) += g.segment<8>(8 * k);
      for (int l = 0; l < np; ++l)
        H.block<8, 8>(8 * sk, 8 * slot.at(prior_.keyframe_ids[l])) += prior_.H.block<8, 8>(8 * k, 8 * l);
    }
  }
  // Residuals of the points hosted by m; each point is Schur-complemented out at once.
  for (ActivePoint& p : m->points) {
    Eigen::VectorXd Hfp = Eigen::VectorXd::Zero(8 * nf);
    double Hpp = 0, bp = 0;
    Eigen::MatrixXd Hff = Eigen::MatrixXd::Zero(8 * nf, 8 * nf);
    Eigen::VectorXd bf = Eigen::VectorXd::Zero(8 * nf);
    int count = 0;
    for (auto& target : keyframes_) {
      if (target.get() == m || IsOutlierTarget(p, target->id)) continue;
      const SE3 T_th = target->T_world_cam().inverse() * m->T_world_cam();
      Eigen::Vector2d uv;
      double d;
      if (!ProjectsInto(p, *m, *target, T_th, &uv, &d)) continue;
      PhotometricCost cost(p, *m, *target, options_.huber_threshold, 0.0,
                           options_.solver == BaSolver::kCeres ? RobustForm::kSqrtHuber : RobustForm::kIrls,
                           LinPose(*m), LinPose(*target));
      const double* params[5] = {m->pose.data(), target->pose.data(), m->light.data(), target->light.data(), &p.idepth};
      Eigen::Matrix<double, kPatternSize, 1> r;
      Eigen::Matrix<double, kPatternSize, 7, Eigen::RowMajor> Jh, Jt;
      Eigen::Matrix<double, kPatternSize, 2, Eigen::RowMajor> Lh, Lt;
      Eigen::Matrix<double, kPatternSize, 1> Jr;
      double* jac[5] = {Jh.data(), Jt.data(), Lh.data(), Lt.data(), Jr.data()};
      double energy = 0;
      cost.EvaluateWithEnergy(params, r.data(), jac, &energy);
      if (!(energy <= std::max(m->energy_threshold, target->energy_threshold))) continue;
      const double w = 1.0;  // the robust weights are in r and J already
      Eigen::Matrix<double, kPatternSize, Eigen::Dynamic> J = Eigen::MatrixXd::Zero(kPatternSize, 8 * nf);
      const int sh = slot.at(m->id), stt = slot.at(target->id);
      J.middleCols<6>(8 * sh) = Jh.leftCols<6>();
      J.middleCols<2>(8 * sh + 6) = Lh;
      J.middleCols<6>(8 * stt) = Jt.leftCols<6>();
      J.middleCols<2>(8 * stt + 6) = Lt;
      Hff += w * J.transpose() * J;
      bf += w * J.transpose() * r;
      Hfp += w * J.transpose() * Jr;
      Hpp += w * Jr.squaredNorm();
      bp += w * Jr.dot(r);
      ++count;
    }
    if (count == 0 || Hpp < 1e-10) continue;
    H += Hff - Hfp * Hfp.transpose() / Hpp;
    b += bf - Hfp * (bp / Hpp);
  }
  // Schur complement of the keyframe's own 8 dimensions.
  const int sm = slot.at(m->id);
  std::vector<int> keep;
  for (int i = 0; i < 8 * nf; ++i)
    if (i / 8 != sm) keep.push_back(i);
  const int nk = int(keep.size());
  Eigen::MatrixXd Hrr(nk, nk), Hrm(nk, 8);
  Eigen::VectorXd br(nk);
  for (int i = 0; i < nk; ++i) {
    br[i] = b[keep[i]];
    for (int j = 0; j < nk; ++j) Hrr(i, j) = H(keep[i], keep[j]);
    for (int j = 0; j < 8; ++j) Hrm(i, j) = H(keep[i], 8 * sm + j);
  }
  const Eigen::Matrix<double, 8, 8> Hmm = H.block<8, 8>(8 * sm, 8 * sm);
  const Eigen::Matrix<double, 8, 1> bm = b.segment<8>(8 * sm);
  Eigen::SelfAdjointEigenSolver<Eigen::Matrix<double, 8, 8>> es(0.5 * (Hmm + Hmm.transpose()));
  Eigen::Matrix<double, 8, 1> inv = Eigen::Matrix<double, 8, 1>::Zero();
  for (int i = 0; i < 8; ++i)
    if (es.eigenvalues()[i] > 1e-8 * std::max(1.0, es.eigenvalues().maxCoeff())) inv[i] = 1.0 / es.eigenvalues()[i];
  const Eigen::Matrix<double, 8, 8> Hmm_inv = es.eigenvectors() * inv.asDiagonal() * es.eigenvectors().transpose();
  MarginalizationPrior next;
  next.H = Hrr - Hrm * Hmm_inv * Hrm.transpose();
  next.b = br - Hrm * Hmm_inv * bm;  // the gradient at the current estimate
  // First-estimate Jacobians: keyframes already in the prior keep their
  // linearization point, the others get the current estimate as theirs for
  // good. The prior is expressed at those points: b0 = b - H dx(current).
  Eigen::VectorXd dx_now = Eigen::VectorXd::Zero(nk);
  int k = 0;
  for (const auto& kf : keyframes_) {
    if (kf.get() == m) continue;
    if (!kf->has_linearization_point) {
      kf->has_linearization_point = true;
      kf->pose_lin = kf->pose;
      kf->light_lin = kf->light;
    }
    next.keyframe_ids.push_back(kf->id);
    next.T0.push_back(PoseFromParams(kf->pose_lin.data()));
    next.light0.push_back({kf->light_lin[0], kf->light_lin[1]});
    dx_now.segment<6>(8 * k) = (next.T0.back().inverse() * kf->T_world_cam()).Log();
    dx_now[8 * k + 6] = kf->light[0] - kf->light_lin[0];
    dx_now[8 * k + 7] = kf->light[1] - kf->light_lin[1];
    ++k;
  }
  next.b -= next.H * dx_now;
  prior_ = std::move(next);
  std::unique_ptr<Keyframe> out = std::move(keyframes_[index]);
  keyframes_.erase(keyframes_.begin() + index);
  return out;
}

std::vector<SparseDepthPoint> Window::DepthsInNewest() const {
  std::vector<SparseDepthPoint> out;
  if (keyframes_.empty()) return out;
  const Keyframe& newest = *keyframes_.back();
  const SE3 T_nw = newest.T_world_cam().inverse();
  for (const auto& kf : keyframes_) {
    const SE3 T_nh = T_nw * kf->T_world_cam();
    for (const ActivePoint& p : kf->points) {
      Eigen::Vector2d uv;
      double d;
      if (kf.get() == &newest) {
        out.push_back({p.u, p.v, float(1.0 / p.idepth)});
      } else if (ProjectsInto(p, *kf, newest, T_nh, &uv, &d)) {
        out.push_back({float(uv.x()), float(uv.y()), float(d)});
      }
    }
  }
  return out;
}

}  // namespace tandem::vo
