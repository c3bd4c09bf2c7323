#include "tandem/eval/report.h"

#include <gtest/gtest.h>

namespace tandem::eval {
namespace {

bool Contains(const std::string& s, const std::string& part) { return s.find(part) != std::string::npos; }

TEST(TrajectoryReport, JsonHasExpectedKeys) {
  Trajectory ref, est;
  for (int i = 0; i < 8; ++i) {
    ref.push_back({double(i), SE3(ExpSO3(Vec3(0, 0, 0.2 * i)), Vec3(std::cos(i), std::sin(i), 0.1 * i))});
    est.push_back({double(i) + 0.001, SE3(ExpSO3(Vec3(0, 0, 0.2 * i)), Vec3(std::cos(i), std::sin(i), 0.1 * i + 0.01))});
  }
  TrajectoryEvalOptions options;
  options.alignment = AlignmentMode::kNone;
  auto e = EvaluateTrajectory(ref, est, options);
  ASSERT_TRUE(e.ok());
  const std::string json = TrajectoryReportJson(*e);
  for (const char* key : {"\"num_ref_poses\": 8", "\"num_matched\": 8", "\"alignment\": \"none\"", "\"scale\": 1",
                          "\"T_ref_est\"", "\"ate\": {", "\"rmse_m\": 0.01", "\"median_m\"", "\"rpe\": {",
                          "\"delta_frames\": 1", "\"rotation\": {", "\"rmse_deg\""}) {
    EXPECT_TRUE(Contains(json, key)) << key << " missing in\n" << json;
  }
  const std::string table = TrajectoryReportTable(*e);
  EXPECT_TRUE(Contains(table, "matched 8"));
  EXPECT_TRUE(Contains(table, "ATE"));
}

TEST(DepthReport, JsonHasExpectedKeys) {
  DepthMetricsAccumulator acc;
  DepthMetrics m;
  m.num_valid = 10;
  m.abs_m = 0.02;
  m.a1 = 0.9;
  acc.Add(m);
  const std::string json = DepthReportJson(acc, {"000001.png"});
  for (const char* key : {"\"num_images\": 1", "\"mean_over_images\"", "\"pooled_over_pixels\"", "\"abs_cm\": 2",
                          "\"a1\": 0.9", "\"a2\"", "\"a3\"", "\"d1\"", "\"abs_rel\"", "\"name\": \"000001.png\""}) {
    EXPECT_TRUE(Contains(json, key)) << key << " missing in\n" << json;
  }
  EXPECT_TRUE(Contains(DepthReportTable(acc), "mean over images"));
}

TEST(MeshReport, JsonHasExpectedKeys) {
  MeshMetrics m;
  m.accuracy_m = 0.01;
  m.completion_m = 0.02;
  m.completion_ratio = 0.75;
  m.num_gt_samples = 100;
  const std::string json = MeshReportJson(m, true);
  for (const char* key : {"\"accuracy_m\": 0.01", "\"completion_m\": 0.02", "\"completion_ratio\": 0.75",
                          "\"precision_ratio\"", "\"threshold_m\": 0.05", "\"num_gt_samples\": 100",
                          "\"observed_only\": true"}) {
    EXPECT_TRUE(Contains(json, key)) << key << " missing in\n" << json;
  }
  EXPECT_TRUE(Contains(MeshReportTable(m, true), "75.00 %"));
}

}  // namespace
}  // namespace tandem::eval
