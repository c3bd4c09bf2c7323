// Evaluation results as JSON documents (for scripts) and short text tables
// (for people). Key names carry units: "rmse_m", "abs_cm", "rotation_deg".
#pragma once

#include <string>

#include "tandem/eval/depth_metrics.h"
#include "tandem/eval/json_writer.h"
#include "tandem/eval/mesh_metrics.h"
#include "tandem/eval/trajectory_metrics.h"

namespace tandem::eval {

/// {"count", "rmse", "mean", "median", "std", "min", "max"} with `unit`
/// appended to each statistic's key, e.g. "rmse_m".
void WriteJson(JsonWriter* w, const ErrorStatistics& stats, const std::string& unit);
/// {"num_valid", "scale", "abs_cm", "abs_rel", "rmse_m", "a1", "a2", "a3", "d1"}.
void WriteJson(JsonWriter* w, const DepthMetrics& m);

/// {"num_ref_poses", "num_est_poses", "num_matched", "alignment", "scale",
///  "ate": {stats}, "rpe": {"delta_frames", "translation": {...},
///  "rotation": {...}}} for one evaluation, as a complete document.
std::string TrajectoryReportJson(const TrajectoryEvaluation& eval);
/// {"num_images", "mean_over_images": {...}, "pooled_over_pixels": {...},
///  "images": [{"name", ...}]}; `names` (may be empty) labels the images.
std::string DepthReportJson(const DepthMetricsAccumulator& acc, const std::vector<std::string>& names = {});
/// {"accuracy_m", "completion_m", "completion_ratio", "precision_ratio",
///  "threshold_m", "num_pred_samples", "num_gt_samples",
///  "num_gt_samples_evaluated", "observed_only"}.
std::string MeshReportJson(const MeshMetrics& m, bool observed_only);

/// A few aligned lines for the terminal.
std::string TrajectoryReportTable(const TrajectoryEvaluation& eval);
std::string DepthReportTable(const DepthMetricsAccumulator& acc);
std::string MeshReportTable(const MeshMetrics& m, bool observed_only);

}  // namespace tandem::eval
