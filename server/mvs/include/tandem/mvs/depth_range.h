// The depth range of each CVA-MVSNet window, by the rule of TANDEM's
// supplementary material: the minimum is fixed (0.01), the maximum starts at
// 10 times the mean depth of the VO's sparse points and then follows 1.5
// times the largest depth predicted in the previous window.
#pragma once

#include <vector>

#include "tandem/common/image.h"
#include "tandem/common/status.h"

namespace tandem::mvs {

struct DepthRangeOptions {
  double depth_min_m = 0.01;         ///< fixed minimum (scene units of the VO)
  double initial_sparse_factor = 10.0;  ///< first maximum = factor * mean sparse depth
  double follow_factor = 1.5;        ///< later maximum = factor * previous predicted maximum
  Status Validate() const;           ///< names the field
};

/// [min, max] of one window, metres (or the VO's scale).
struct DepthRange {
  double min_m = 0.0, max_m = 0.0;
};

/// Tracks the rule over a session's windows. Not thread-safe.
class DepthRangeRule {
 public:
  explicit DepthRangeRule(DepthRangeOptions options = {});

  /// The range for the next window. Until a prediction was observed the
  /// maximum comes from `mean_sparse_depth_m` (> depth_min_m, finite; the
  /// error says so otherwise); after that the argument is not used.
  StatusOr<DepthRange> Next(double mean_sparse_depth_m) const;
  /// Mean of the positive, finite sparse depths (InvalidArgument if none).
  static StatusOr<double> MeanDepth(const std::vector<float>& sparse_depths_m);

  /// Feeds the depth map predicted for a window: its largest positive, finite
  /// value becomes the base of the next maximum. A map with no such value
  /// above depth_min_m changes nothing (returns false).
  bool Observe(const DepthMap& predicted);
  bool ObserveMax(double max_depth_m);

  bool has_prediction() const { return previous_max_m_ > 0.0; }
  void Reset() { previous_max_m_ = 0.0; }
  const DepthRangeOptions& options() const { return options_; }

 private:
  DepthRangeOptions options_;
  double previous_max_m_ = 0.0;
};

}  // namespace tandem::mvs
