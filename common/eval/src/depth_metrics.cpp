#include "tandem/eval/depth_metrics.h"

#include <algorithm>
#include <cmath>
#include <string>

namespace tandem::eval {
namespace {

double Median(std::vector<float>* v) {
  const size_t mid = v->size() / 2;
  std::nth_element(v->begin(), v->begin() + long(mid), v->end());
  const double upper = (*v)[mid];
  if (v->size() % 2) return upper;
  const double lower = *std::max_element(v->begin(), v->begin() + long(mid));
  return 0.5 * (lower + upper);
}

}  // namespace

Status DepthEvalOptions::Validate() const {
  if (scaling == DepthScaling::kGiven && !(std::isfinite(scale) && scale > 0)) {
    return InvalidArgument("scale must be finite and > 0, got " + std::to_string(scale));
  }
  if (!(min_depth_m >= 0) || !(max_depth_m > min_depth_m)) {
    return InvalidArgument("min_depth_m/max_depth_m must satisfy 0 <= min < max");
  }
  return Status::Ok();
}

StatusOr<DepthMetrics> ComputeDepthMetrics(const DepthMap& gt, const DepthMap& pred, const DepthEvalOptions& options) {
  TANDEM_RETURN_IF_ERROR(options.Validate());
  if (gt.width() != pred.width() || gt.height() != pred.height()) {
    return InvalidArgument("depth sizes differ: ground truth " + std::to_string(gt.width()) + "x" +
                           std::to_string(gt.height()) + ", prediction " + std::to_string(pred.width()) + "x" +
                           std::to_string(pred.height()));
  }
  std::vector<size_t> valid;
  valid.reserve(gt.size());
  for (size_t i = 0; i < gt.size(); ++i) {
    const float g = gt.data()[i], p = pred.data()[i];
    if (IsValidDepth(g) && IsValidDepth(p) && g >= options.min_depth_m && g <= options.max_depth_m) {
      valid.push_back(i);
    }
  }
  if (valid.empty()) return FailedPrecondition("no pixel has a valid depth in both ground truth and prediction");

  DepthMetrics m;
  m.num_valid = valid.size();
  if (options.scaling == DepthScaling::kGiven) {
    m.scale = options.scale;
  } else if (options.scaling == DepthScaling::kMedian) {
    std::vector<float> g, p;
    g.reserve(valid.size());
    p.reserve(valid.size());
    for (size_t i : valid) {
      g.push_back(gt.data()[i]);
      p.push_back(pred.data()[i]);
    }
    m.scale = Median(&g) / Median(&p);
  }
  double sum_abs = 0, sum_rel = 0, sum_sq = 0;
  size_t n1 = 0, n2 = 0, n3 = 0, nd = 0;
  for (size_t i : valid) {
    const double g = gt.data()[i];
    const double p = m.scale * pred.data()[i];
    const double err = std::abs(p - g);
    const double rel = err / g;
    sum_abs += err;
    sum_rel += rel;
    sum_sq += err * err;
    n1 += rel < 0.1;
    n2 += rel < 0.01;
    n3 += rel < 0.001;
    nd += std::max(p / g, g / p) < 1.25;
  }
  const double n = double(valid.size());
  m.abs_m = sum_abs / n;
  m.abs_rel = sum_rel / n;
  m.rmse_m = std::sqrt(sum_sq / n);
  m.a1 = double(n1) / n;
  m.a2 = double(n2) / n;
  m.a3 = double(n3) / n;
  m.d1 = double(nd) / n;
  return m;
}

void DepthMetricsAccumulator::Add(const DepthMetrics& image) { images_.push_back(image); }

DepthMetrics DepthMetricsAccumulator::MeanOverImages() const {
  DepthMetrics out;
  out.scale = 0;
  if (images_.empty()) return DepthMetrics{};
  for (const DepthMetrics& m : images_) {
    out.num_valid += m.num_valid;
    out.scale += m.scale;
    out.abs_m += m.abs_m;
    out.abs_rel += m.abs_rel;
    out.rmse_m += m.rmse_m;
    out.a1 += m.a1;
    out.a2 += m.a2;
    out.a3 += m.a3;
    out.d1 += m.d1;
  }
  const double n = double(images_.size());
  for (double* v : {&out.scale, &out.abs_m, &out.abs_rel, &out.rmse_m, &out.a1, &out.a2, &out.a3, &out.d1}) *v /= n;
  return out;
}

DepthMetrics DepthMetricsAccumulator::PooledOverPixels() const {
  DepthMetrics out;
  out.scale = 0;
  if (images_.empty()) return DepthMetrics{};
  double sum_sq = 0;
  for (const DepthMetrics& m : images_) {
    const double w = double(m.num_valid);
    out.num_valid += m.num_valid;
    out.scale += w * m.scale;
    out.abs_m += w * m.abs_m;
    out.abs_rel += w * m.abs_rel;
    sum_sq += w * m.rmse_m * m.rmse_m;
    out.a1 += w * m.a1;
    out.a2 += w * m.a2;
    out.a3 += w * m.a3;
    out.d1 += w * m.d1;
  }
  const double n = double(out.num_valid);
  for (double* v : {&out.scale, &out.abs_m, &out.abs_rel, &out.a1, &out.a2, &out.a3, &out.d1}) *v /= n;
  out.rmse_m = std::sqrt(sum_sq / n);
  return out;
}

}  // namespace tandem::eval
