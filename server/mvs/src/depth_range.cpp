#include "tandem/mvs/depth_range.h"

#include <cmath>
#include <string>

namespace tandem::mvs {

Status DepthRangeOptions::Validate() const {
  if (!std::isfinite(depth_min_m) || depth_min_m <= 0.0) {
    return InvalidArgument("depth_min_m = " + std::to_string(depth_min_m) + ": must be positive");
  }
  if (!std::isfinite(initial_sparse_factor) || initial_sparse_factor <= 1.0) {
    return InvalidArgument("initial_sparse_factor = " + std::to_string(initial_sparse_factor) + ": must be > 1");
  }
  if (!std::isfinite(follow_factor) || follow_factor <= 1.0) {
    return InvalidArgument("follow_factor = " + std::to_string(follow_factor) + ": must be > 1");
  }
  return Status::Ok();
}

DepthRangeRule::DepthRangeRule(DepthRangeOptions options) : options_(options) {}

StatusOr<DepthRange> DepthRangeRule::Next(double mean_sparse_depth_m) const {
  TANDEM_RETURN_IF_ERROR(options_.Validate());
  DepthRange r;
  r.min_m = options_.depth_min_m;
  if (has_prediction()) {
    r.max_m = options_.follow_factor * previous_max_m_;
  } else {
    if (!std::isfinite(mean_sparse_depth_m) || mean_sparse_depth_m <= 0.0) {
      return InvalidArgument("mean sparse depth " + std::to_string(mean_sparse_depth_m) +
                             " m: the first window needs a positive mean depth of the VO's points");
    }
    r.max_m = options_.initial_sparse_factor * mean_sparse_depth_m;
  }
  if (!(r.max_m > r.min_m)) {
    return InvalidArgument("depth range [" + std::to_string(r.min_m) + ", " + std::to_string(r.max_m) +
                           "] is empty (the scene is closer than depth_min_m)");
  }
  return r;
}

StatusOr<double> DepthRangeRule::MeanDepth(const std::vector<float>& sparse_depths_m) {
  double sum = 0.0;
  size_t n = 0;
  for (float d : sparse_depths_m) {
    if (std::isfinite(d) && d > 0.0f) {
      sum += d;
      ++n;
    }
  }
  if (n == 0) return InvalidArgument("no positive, finite sparse depth among " + std::to_string(sparse_depths_m.size()));
  return sum / double(n);
}

bool DepthRangeRule::ObserveMax(double max_depth_m) {
  if (!std::isfinite(max_depth_m) || max_depth_m <= options_.depth_min_m) return false;
  previous_max_m_ = max_depth_m;
  return true;
}

bool DepthRangeRule::Observe(const DepthMap& predicted) {
  float max_depth = 0.0f;
  for (float d : predicted.pixels()) {
    if (std::isfinite(d) && d > max_depth) max_depth = d;
  }
  return ObserveMax(max_depth);
}

}  // namespace tandem::mvs
