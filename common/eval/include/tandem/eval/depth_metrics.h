// Depth-map accuracy with TANDEM's definitions (tum-vision/tandem,
// cva_mvsnet/models/module.py, eval_errors), per image and over a sequence.
//
// Over the pixels where both maps are valid (IsValidDepth), with
// rel = |pred - gt| / gt:
//   abs      mean |pred - gt| (reported in cm as TANDEM's tables do)
//   abs_rel  mean rel
//   a1/a2/a3 share of pixels with rel < 0.1 / 0.01 / 0.001
//   d1       share with max(pred / gt, gt / pred) < 1.25 (Eigen et al.)
//   rmse     sqrt(mean (pred - gt)^2)
// The prediction may first be multiplied by a scale: a given one, or the
// per-image median ratio median(gt) / median(pred) over the valid pixels
// (for monocular, scale-free predictions).
#pragma once

#include <cstddef>
#include <vector>

#include "tandem/common/image.h"
#include "tandem/common/status.h"

namespace tandem::eval {

enum class DepthScaling {
  kNone,
  kGiven,     // multiply the prediction by DepthEvalOptions::scale
  kMedian,    // per image: median(gt) / median(pred)
};

struct DepthEvalOptions {
  DepthScaling scaling = DepthScaling::kNone;
  double scale = 1.0;  // used by kGiven
  /// Ground truth outside [min_depth_m, max_depth_m] is ignored (TANDEM
  /// evaluates 0.01 m to 10 m on Replica); the defaults ignore nothing.
  double min_depth_m = 0.0;
  double max_depth_m = 1e30;

  Status Validate() const;
};

struct DepthMetrics {
  size_t num_valid = 0;  // pixels valid in both maps (and in range)
  double scale = 1.0;    // scale applied to the prediction
  double abs_m = 0, abs_rel = 0, rmse_m = 0;
  double a1 = 0, a2 = 0, a3 = 0, d1 = 0;

  double abs_cm() const { return 100.0 * abs_m; }
};

/// Metrics of one prediction against its ground truth. Fails on different
/// sizes, and when no pixel is valid in both (or the median scale is
/// undefined).
StatusOr<DepthMetrics> ComputeDepthMetrics(const DepthMap& gt, const DepthMap& pred,
                                           const DepthEvalOptions& options = {});

/// Accumulates per-image metrics over a sequence.
class DepthMetricsAccumulator {
 public:
  void Add(const DepthMetrics& image);
  size_t num_images() const { return images_.size(); }
  const std::vector<DepthMetrics>& images() const { return images_; }
  /// Mean of the per-image metrics (TANDEM's convention); num_valid is the
  /// total and scale the mean scale.
  DepthMetrics MeanOverImages() const;
  /// Every valid pixel of the sequence weighted equally.
  DepthMetrics PooledOverPixels() const;

 private:
  std::vector<DepthMetrics> images_;
};

}  // namespace tandem::eval
