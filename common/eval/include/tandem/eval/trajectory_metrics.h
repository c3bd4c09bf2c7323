// Trajectory accuracy: time-stamp association, absolute trajectory error
// (ATE) after Umeyama alignment, and relative pose error (RPE).
//
// The definitions follow the tool evo (github.com/MichaelGrupp/evo), so that
// numbers computed here and with `evo_ape tum REF EST [-a [-s]]` agree:
//  - association iterates over the shorter trajectory (the estimate when both
//    are equally long) and pairs each stamp with the nearest stamp of the
//    other one, keeping the pair when |difference| <= max_diff_s; a stamp of
//    the longer trajectory may be used by several pairs;
//  - the estimate is aligned to the reference (p_ref ~ s R p_est + t) on all
//    associated pairs;
//  - ATE is the translation error |t_ref - t_est_aligned| per pair;
//  - RPE over `delta` frames uses the pairs (0, d), (d, 2d), ... of the
//    associated poses, E = (Q_i^-1 Q_j)^-1 (P_i^-1 P_j) with Q the reference
//    and P the aligned estimate; its translation norm and rotation angle.
// Standard deviations are population ones (divided by n), as numpy's.
#pragma once

#include <cstddef>
#include <string>
#include <utility>
#include <vector>

#include "tandem/common/geometry.h"
#include "tandem/common/io.h"
#include "tandem/common/status.h"

namespace tandem::eval {

/// Default maximum time-stamp difference of an associated pair (seconds).
constexpr double kDefaultMaxTimeDiffS = 0.01;
/// Default RPE step, in associated frames.
constexpr int kDefaultRpeDeltaFrames = 1;

/// One associated pair: indices into the reference and the estimate.
struct IndexPair {
  size_t ref = 0;
  size_t est = 0;
};

/// evo's association (see above), in the order of the shorter trajectory.
/// `est_offset_s` is added to the estimate's stamps first (evo's --t_offset).
std::vector<IndexPair> AssociateTimestamps(const Trajectory& ref, const Trajectory& est,
                                           double max_diff_s = kDefaultMaxTimeDiffS, double est_offset_s = 0.0);

enum class AlignmentMode {
  kNone,  // compare as given
  kSE3,   // rigid (evo -a)
  kSim3,  // similarity, for monocular estimates (evo -as)
};
const char* AlignmentModeName(AlignmentMode mode);
/// "none", "se3" or "sim3".
StatusOr<AlignmentMode> ParseAlignmentMode(const std::string& name);

/// Summary of a list of errors.
struct ErrorStatistics {
  size_t count = 0;
  double rmse = 0, mean = 0, median = 0, std = 0, min = 0, max = 0;
};
/// Statistics of `errors` (all zero when empty).
ErrorStatistics ComputeStatistics(const std::vector<double>& errors);

struct TrajectoryEvalOptions {
  double max_time_diff_s = kDefaultMaxTimeDiffS;
  double est_time_offset_s = 0.0;
  AlignmentMode alignment = AlignmentMode::kSim3;
  int rpe_delta_frames = kDefaultRpeDeltaFrames;

  /// Non-negative finite max_time_diff_s, rpe_delta_frames >= 1; the error
  /// names the field.
  Status Validate() const;
};

struct AteResult {
  AlignmentMode alignment = AlignmentMode::kNone;
  /// Maps estimate coordinates to reference ones (identity for kNone; scale
  /// 1 for kSE3).
  Sim3 T_ref_est;
  ErrorStatistics translation_m;
  std::vector<double> errors_m;  // one per associated pair
};

struct RpeResult {
  int delta_frames = kDefaultRpeDeltaFrames;
  ErrorStatistics translation_m;
  ErrorStatistics rotation_deg;
};

struct TrajectoryEvaluation {
  size_t num_ref = 0, num_est = 0;
  std::vector<IndexPair> pairs;
  AteResult ate;
  RpeResult rpe;
  /// The associated reference poses, and the associated estimate after
  /// alignment (same length, pair by pair).
  Trajectory ref_matched;
  Trajectory est_matched_aligned;
  /// The whole estimate after alignment (for plots).
  Trajectory est_aligned;
};

/// ATE of already associated, equally long pose lists (estimate aligned to
/// the reference). Fails on < 3 poses for an alignment, or degenerate ones.
StatusOr<AteResult> ComputeAte(const Trajectory& ref, const Trajectory& est, AlignmentMode alignment);

/// RPE of associated, equally long pose lists (already aligned). Fails when
/// fewer than delta + 1 poses are given.
StatusOr<RpeResult> ComputeRpe(const Trajectory& ref, const Trajectory& est, int delta_frames);

/// Associates, aligns and computes ATE and RPE. Fails when nothing
/// associates (the message gives both time ranges) or alignment fails.
StatusOr<TrajectoryEvaluation> EvaluateTrajectory(const Trajectory& ref, const Trajectory& est,
                                                  const TrajectoryEvalOptions& options = {});

}  // namespace tandem::eval
