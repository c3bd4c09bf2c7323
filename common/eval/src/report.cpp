#include "tandem/eval/report.h"

#include <cstdarg>
#include <cstdio>
#include <utility>

namespace tandem::eval {
namespace {

std::string Format(const char* fmt, ...) __attribute__((format(printf, 1, 2)));
std::string Format(const char* fmt, ...) {
  char buf[512];
  va_list args;
  va_start(args, fmt);
  std::vsnprintf(buf, sizeof(buf), fmt, args);
  va_end(args);
  return buf;
}

std::string StatsLine(const char* name, const ErrorStatistics& s, const char* unit, double factor) {
  return Format("%-14s rmse %9.6f  mean %9.6f  median %9.6f  std %9.6f  min %9.6f  max %9.6f %s (n=%zu)\n", name,
                factor * s.rmse, factor * s.mean, factor * s.median, factor * s.std, factor * s.min, factor * s.max,
                unit, s.count);
}

}  // namespace

void WriteJson(JsonWriter* w, const ErrorStatistics& s, const std::string& unit) {
  const std::string suffix = unit.empty() ? "" : "_" + unit;
  w->BeginObject();
  w->Field("count", uint64_t(s.count));
  w->Field("rmse" + suffix, s.rmse);
  w->Field("mean" + suffix, s.mean);
  w->Field("median" + suffix, s.median);
  w->Field("std" + suffix, s.std);
  w->Field("min" + suffix, s.min);
  w->Field("max" + suffix, s.max);
  w->EndObject();
}

void WriteJson(JsonWriter* w, const DepthMetrics& m) {
  w->BeginObject();
  w->Field("num_valid", uint64_t(m.num_valid));
  w->Field("scale", m.scale);
  w->Field("abs_cm", m.abs_cm());
  w->Field("abs_rel", m.abs_rel);
  w->Field("rmse_m", m.rmse_m);
  w->Field("a1", m.a1);
  w->Field("a2", m.a2);
  w->Field("a3", m.a3);
  w->Field("d1", m.d1);
  w->EndObject();
}

std::string TrajectoryReportJson(const TrajectoryEvaluation& e) {
  JsonWriter w;
  w.BeginObject();
  w.Field("num_ref_poses", uint64_t(e.num_ref));
  w.Field("num_est_poses", uint64_t(e.num_est));
  w.Field("num_matched", uint64_t(e.pairs.size()));
  w.Field("alignment", AlignmentModeName(e.ate.alignment));
  w.Field("scale", e.ate.T_ref_est.scale());
  w.Key("T_ref_est").BeginArray();
  const Mat4 T = e.ate.T_ref_est.matrix();
  for (int r = 0; r < 4; ++r) {
    w.BeginArray();
    for (int c = 0; c < 4; ++c) w.Value(T(r, c));
    w.EndArray();
  }
  w.EndArray();
  w.Key("ate");
  WriteJson(&w, e.ate.translation_m, "m");
  w.Key("rpe").BeginObject();
  w.Field("delta_frames", e.rpe.delta_frames);
  w.Key("translation");
  WriteJson(&w, e.rpe.translation_m, "m");
  w.Key("rotation");
  WriteJson(&w, e.rpe.rotation_deg, "deg");
  w.EndObject();
  w.EndObject();
  return w.str();
}

std::string DepthReportJson(const DepthMetricsAccumulator& acc, const std::vector<std::string>& names) {
  JsonWriter w;
  w.BeginObject();
  w.Field("num_images", uint64_t(acc.num_images()));
  w.Key("mean_over_images");
  WriteJson(&w, acc.MeanOverImages());
  w.Key("pooled_over_pixels");
  WriteJson(&w, acc.PooledOverPixels());
  w.Key("images").BeginArray();
  for (size_t i = 0; i < acc.images().size(); ++i) {
    const DepthMetrics& m = acc.images()[i];
    w.BeginObject();
    w.Field("name", i < names.size() ? names[i] : std::to_string(i));
    w.Field("num_valid", uint64_t(m.num_valid));
    w.Field("scale", m.scale);
    w.Field("abs_cm", m.abs_cm());
    w.Field("abs_rel", m.abs_rel);
    w.Field("rmse_m", m.rmse_m);
    w.Field("a1", m.a1);
    w.Field("a2", m.a2);
    w.Field("a3", m.a3);
    w.Field("d1", m.d1);
    w.EndObject();
  }
  w.EndArray();
  w.EndObject();
  return w.str();
}

std::string MeshReportJson(const MeshMetrics& m, bool observed_only) {
  JsonWriter w;
  w.BeginObject();
  w.Field("accuracy_m", m.accuracy_m);
  w.Field("completion_m", m.completion_m);
  w.Field("completion_ratio", m.completion_ratio);
  w.Field("precision_ratio", m.precision_ratio);
  w.Field("threshold_m", m.threshold_m);
  w.Field("num_pred_samples", uint64_t(m.num_pred_samples));
  w.Field("num_gt_samples", uint64_t(m.num_gt_samples));
  w.Field("num_gt_samples_evaluated", uint64_t(m.num_gt_samples_evaluated));
  w.Field("observed_only", observed_only);
  w.EndObject();
  return w.str();
}

std::string TrajectoryReportTable(const TrajectoryEvaluation& e) {
  std::string s;
  s += Format("poses          reference %zu, estimate %zu, matched %zu\n", e.num_ref, e.num_est, e.pairs.size());
  s += Format("alignment      %s, scale %.6f\n", AlignmentModeName(e.ate.alignment), e.ate.T_ref_est.scale());
  s += StatsLine("ATE", e.ate.translation_m, "m", 1.0);
  char name[32];
  std::snprintf(name, sizeof(name), "RPE trans (%d)", e.rpe.delta_frames);
  s += StatsLine(name, e.rpe.translation_m, "m", 1.0);
  std::snprintf(name, sizeof(name), "RPE rot (%d)", e.rpe.delta_frames);
  s += StatsLine(name, e.rpe.rotation_deg, "deg", 1.0);
  return s;
}

std::string DepthReportTable(const DepthMetricsAccumulator& acc) {
  std::string s = Format("%-20s %8s %9s %8s %8s %8s %8s %8s %12s\n", "", "abs[cm]", "abs_rel", "a1", "a2", "a3", "d1",
                         "scale", "valid px");
  for (const auto& [label, m] : {std::pair{"mean over images", acc.MeanOverImages()},
                                 std::pair{"pooled over pixels", acc.PooledOverPixels()}}) {
    s += Format("%-20s %8.3f %9.5f %8.4f %8.4f %8.4f %8.4f %8.4f %12zu\n", label, m.abs_cm(), m.abs_rel, m.a1, m.a2,
                m.a3, m.d1, m.scale, m.num_valid);
  }
  s += Format("(%zu images)\n", acc.num_images());
  return s;
}

std::string MeshReportTable(const MeshMetrics& m, bool observed_only) {
  std::string s;
  s += Format("accuracy          %.4f m (%.2f cm)\n", m.accuracy_m, 100.0 * m.accuracy_m);
  s += Format("completion        %.4f m (%.2f cm)%s\n", m.completion_m, 100.0 * m.completion_m,
              observed_only ? " over observed GT" : "");
  s += Format("completion ratio  %.2f %% within %.3f m\n", 100.0 * m.completion_ratio, m.threshold_m);
  s += Format("precision ratio   %.2f %% within %.3f m\n", 100.0 * m.precision_ratio, m.threshold_m);
  s += Format("samples           predicted %zu, GT %zu (%zu evaluated for completion)\n", m.num_pred_samples,
              m.num_gt_samples, m.num_gt_samples_evaluated);
  return s;
}

}  // namespace tandem::eval
