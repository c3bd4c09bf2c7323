#include "tandem/eval/trajectory_metrics.h"

#include <algorithm>
#include <cmath>
#include <cstdio>

#include "tandem/common/alignment.h"

namespace tandem::eval {
namespace {

bool IsSorted(const Trajectory& traj) {
  for (size_t i = 1; i < traj.size(); ++i) {
    if (traj[i].timestamp < traj[i - 1].timestamp) return false;
  }
  return true;
}

// Index of the stamp of `traj` nearest to `t`, the first one on ties (as
// numpy's argmin), plus its distance.
std::pair<size_t, double> Nearest(const Trajectory& traj, double offset, double t, bool sorted) {
  if (!sorted) {
    size_t best = 0;
    double best_diff = std::abs(traj[0].timestamp + offset - t);
    for (size_t i = 1; i < traj.size(); ++i) {
      const double diff = std::abs(traj[i].timestamp + offset - t);
      if (diff < best_diff) {
        best_diff = diff;
        best = i;
      }
    }
    return {best, best_diff};
  }
  const auto it = std::lower_bound(traj.begin(), traj.end(), t,
                                   [offset](const StampedPose& p, double v) { return p.timestamp + offset < v; });
  size_t hi = size_t(it - traj.begin());
  size_t best = hi < traj.size() ? hi : traj.size() - 1;
  double best_diff = std::abs(traj[best].timestamp + offset - t);
  if (hi > 0) {
    size_t lo = hi - 1;
    while (lo > 0 && traj[lo - 1].timestamp == traj[lo].timestamp) --lo;  // first of equal stamps
    const double diff = std::abs(traj[lo].timestamp + offset - t);
    if (diff <= best_diff) {
      best_diff = diff;
      best = lo;
    }
  }
  return {best, best_diff};
}

std::string TimeRange(const Trajectory& traj) {
  char buf[96];
  std::snprintf(buf, sizeof(buf), "[%.6f, %.6f] s", traj.front().timestamp, traj.back().timestamp);
  return buf;
}

}  // namespace

std::vector<IndexPair> AssociateTimestamps(const Trajectory& ref, const Trajectory& est, double max_diff_s,
                                           double est_offset_s) {
  std::vector<IndexPair> pairs;
  if (ref.empty() || est.empty()) return pairs;
  const bool est_longer = est.size() > ref.size();
  const Trajectory& shorter = est_longer ? ref : est;
  const Trajectory& longer = est_longer ? est : ref;
  // Offsets are expressed on the longer one, as evo does.
  const double offset_longer = est_longer ? est_offset_s : -est_offset_s;
  const bool sorted = IsSorted(longer);
  for (size_t i = 0; i < shorter.size(); ++i) {
    const auto [j, diff] = Nearest(longer, offset_longer, shorter[i].timestamp, sorted);
    if (diff <= max_diff_s) pairs.push_back(est_longer ? IndexPair{i, j} : IndexPair{j, i});
  }
  return pairs;
}

const char* AlignmentModeName(AlignmentMode mode) {
  switch (mode) {
    case AlignmentMode::kNone: return "none";
    case AlignmentMode::kSE3: return "se3";
    case AlignmentMode::kSim3: return "sim3";
  }
  return "?";
}

StatusOr<AlignmentMode> ParseAlignmentMode(const std::string& name) {
  if (name == "none") return AlignmentMode::kNone;
  if (name == "se3") return AlignmentMode::kSE3;
  if (name == "sim3") return AlignmentMode::kSim3;
  return InvalidArgument("alignment '" + name + "' is not one of none, se3, sim3");
}

ErrorStatistics ComputeStatistics(const std::vector<double>& errors) {
  ErrorStatistics s;
  s.count = errors.size();
  if (errors.empty()) return s;
  double sum = 0, sum_sq = 0;
  for (double e : errors) {
    sum += e;
    sum_sq += e * e;
  }
  const double n = double(errors.size());
  s.mean = sum / n;
  s.rmse = std::sqrt(sum_sq / n);
  double var = 0;
  for (double e : errors) var += (e - s.mean) * (e - s.mean);
  s.std = std::sqrt(var / n);
  std::vector<double> sorted = errors;
  std::sort(sorted.begin(), sorted.end());
  s.min = sorted.front();
  s.max = sorted.back();
  const size_t mid = sorted.size() / 2;
  s.median = sorted.size() % 2 ? sorted[mid] : 0.5 * (sorted[mid - 1] + sorted[mid]);
  return s;
}

Status TrajectoryEvalOptions::Validate() const {
  if (!std::isfinite(max_time_diff_s) || max_time_diff_s < 0) {
    return InvalidArgument("max_time_diff_s must be finite and >= 0, got " + std::to_string(max_time_diff_s));
  }
  if (!std::isfinite(est_time_offset_s)) return InvalidArgument("est_time_offset_s must be finite");
  if (rpe_delta_frames < 1) {
    return InvalidArgument("rpe_delta_frames must be >= 1, got " + std::to_string(rpe_delta_frames));
  }
  return Status::Ok();
}

StatusOr<AteResult> ComputeAte(const Trajectory& ref, const Trajectory& est, AlignmentMode alignment) {
  if (ref.size() != est.size()) {
    return InvalidArgument("ComputeAte: " + std::to_string(ref.size()) + " reference poses but " +
                           std::to_string(est.size()) + " estimated poses");
  }
  if (ref.empty()) return InvalidArgument("ComputeAte: no poses");
  AteResult result;
  result.alignment = alignment;
  if (alignment != AlignmentMode::kNone) {
    std::vector<Vec3> src, dst;
    src.reserve(est.size());
    dst.reserve(ref.size());
    for (size_t i = 0; i < ref.size(); ++i) {
      src.push_back(est[i].T_world_cam.translation());
      dst.push_back(ref[i].T_world_cam.translation());
    }
    auto sim = UmeyamaAlignment(src, dst, alignment == AlignmentMode::kSim3);
    if (!sim.ok()) return Status(sim.status().code(), "ATE alignment failed: " + sim.status().message());
    result.T_ref_est = *sim;
  }
  result.errors_m.reserve(ref.size());
  for (size_t i = 0; i < ref.size(); ++i) {
    const Vec3 aligned = result.T_ref_est * est[i].T_world_cam.translation();
    result.errors_m.push_back((ref[i].T_world_cam.translation() - aligned).norm());
  }
  result.translation_m = ComputeStatistics(result.errors_m);
  return result;
}

StatusOr<RpeResult> ComputeRpe(const Trajectory& ref, const Trajectory& est, int delta_frames) {
  if (ref.size() != est.size()) {
    return InvalidArgument("ComputeRpe: " + std::to_string(ref.size()) + " reference poses but " +
                           std::to_string(est.size()) + " estimated poses");
  }
  if (delta_frames < 1) return InvalidArgument("ComputeRpe: delta_frames must be >= 1");
  if (ref.size() < size_t(delta_frames) + 1) {
    return InvalidArgument("ComputeRpe: " + std::to_string(ref.size()) + " poses are too few for delta " +
                           std::to_string(delta_frames));
  }
  RpeResult result;
  result.delta_frames = delta_frames;
  std::vector<double> trans, rot;
  const size_t d = size_t(delta_frames);
  for (size_t i = 0; i + d < ref.size(); i += d) {
    const SE3 Q_ij = ref[i].T_world_cam.inverse() * ref[i + d].T_world_cam;
    const SE3 P_ij = est[i].T_world_cam.inverse() * est[i + d].T_world_cam;
    const SE3 E = Q_ij.inverse() * P_ij;
    trans.push_back(E.translation().norm());
    rot.push_back(RotationAngle(E) * (180.0 / 3.14159265358979323846));
  }
  result.translation_m = ComputeStatistics(trans);
  result.rotation_deg = ComputeStatistics(rot);
  return result;
}

StatusOr<TrajectoryEvaluation> EvaluateTrajectory(const Trajectory& ref, const Trajectory& est,
                                                  const TrajectoryEvalOptions& options) {
  TANDEM_RETURN_IF_ERROR(options.Validate());
  if (ref.empty()) return InvalidArgument("the reference trajectory is empty");
  if (est.empty()) return InvalidArgument("the estimated trajectory is empty");
  TrajectoryEvaluation out;
  out.num_ref = ref.size();
  out.num_est = est.size();
  out.pairs = AssociateTimestamps(ref, est, options.max_time_diff_s, options.est_time_offset_s);
  if (out.pairs.empty()) {
    return FailedPrecondition("no time stamps associate within " + std::to_string(options.max_time_diff_s) +
                              " s: reference spans " + TimeRange(ref) + ", estimate " + TimeRange(est));
  }
  Trajectory est_matched;
  for (const IndexPair& p : out.pairs) {
    out.ref_matched.push_back(ref[p.ref]);
    est_matched.push_back(est[p.est]);
  }
  TANDEM_ASSIGN_OR_RETURN(out.ate, ComputeAte(out.ref_matched, est_matched, options.alignment));
  for (const StampedPose& p : est_matched) {
    out.est_matched_aligned.push_back({p.timestamp, out.ate.T_ref_est.TransformPose(p.T_world_cam)});
  }
  for (const StampedPose& p : est) {
    out.est_aligned.push_back({p.timestamp, out.ate.T_ref_est.TransformPose(p.T_world_cam)});
  }
  if (out.pairs.size() > size_t(options.rpe_delta_frames)) {
    TANDEM_ASSIGN_OR_RETURN(out.rpe, ComputeRpe(out.ref_matched, out.est_matched_aligned, options.rpe_delta_frames));
  } else {
    out.rpe.delta_frames = options.rpe_delta_frames;  // too few pairs: empty statistics
  }
  return out;
}

}  // namespace tandem::eval
