#include "tandem/eval/trajectory_metrics.h"

#include <cmath>

#include <gtest/gtest.h>

#include "tandem/eval/trajectory_io.h"
#include "test_utils.h"

namespace tandem::eval {
namespace {

Trajectory Stamps(const std::vector<double>& t) {
  Trajectory traj;
  for (double s : t) traj.push_back({s, SE3()});
  return traj;
}

std::vector<std::pair<size_t, size_t>> AsPairs(const std::vector<IndexPair>& p) {
  std::vector<std::pair<size_t, size_t>> out;
  for (const IndexPair& x : p) out.emplace_back(x.ref, x.est);
  return out;
}
using Pairs = std::vector<std::pair<size_t, size_t>>;

// ---- evo reference numbers (../shared/data/README.md) -------------------------

struct EvoRow {
  const char* est;
  const char* ref;
  size_t matched;
  double se3_rmse, sim3_rmse, sim3_scale;
};

class EvoComparison : public ::testing::TestWithParam<EvoRow> {};

TEST_P(EvoComparison, ReproducesEvoApe) {
  const EvoRow& row = GetParam();
  TANDEM_REQUIRE_SHARED(ref_path, std::string("trajectories/") + row.ref);
  TANDEM_REQUIRE_SHARED(est_path, std::string("trajectories/") + row.est);
  auto ref = ReadTrajectory(ref_path);
  auto est = ReadTrajectory(est_path);
  ASSERT_TRUE(ref.ok()) << ref.status().ToString();
  ASSERT_TRUE(est.ok()) << est.status().ToString();

  TrajectoryEvalOptions options;
  options.alignment = AlignmentMode::kSE3;
  auto se3 = EvaluateTrajectory(ref->poses, est->poses, options);
  ASSERT_TRUE(se3.ok()) << se3.status().ToString();
  EXPECT_EQ(se3->pairs.size(), row.matched);
  EXPECT_EQ(se3->ate.translation_m.count, row.matched);
  EXPECT_NEAR(se3->ate.translation_m.rmse, row.se3_rmse, 1e-4);
  EXPECT_DOUBLE_EQ(se3->ate.T_ref_est.scale(), 1.0);

  options.alignment = AlignmentMode::kSim3;
  auto sim3 = EvaluateTrajectory(ref->poses, est->poses, options);
  ASSERT_TRUE(sim3.ok()) << sim3.status().ToString();
  EXPECT_EQ(sim3->pairs.size(), row.matched);
  EXPECT_NEAR(sim3->ate.translation_m.rmse, row.sim3_rmse, 1e-4);
  EXPECT_NEAR(sim3->ate.T_ref_est.scale(), row.sim3_scale, 1e-4);
}

INSTANTIATE_TEST_SUITE_P(
    SharedData, EvoComparison,
    ::testing::Values(EvoRow{"freiburg1_xyz-rgbdslam.txt", "freiburg1_xyz-groundtruth.txt", 785, 0.013470, 0.013389,
                             1.008001},
                      EvoRow{"freiburg1_xyz-ORB_kf_mono.txt", "freiburg1_xyz-groundtruth.txt", 32, 0.024302,
                             0.009755, 1.105622},
                      EvoRow{"fr2_desk_ORB_kf_mono.txt", "fr2_desk_groundtruth.txt", 118, 0.939049, 0.007729,
                             2.228022}));

// ---- association --------------------------------------------------------------

TEST(AssociateTimestamps, IteratesOverTheShorterAndRespectsMaxDiff) {
  // The estimate is shorter: each estimate stamp looks for the nearest reference stamp.
  const Trajectory ref = Stamps({0.0, 1.0, 2.0, 3.0});
  const Trajectory est = Stamps({0.005, 1.02, 2.0});
  EXPECT_EQ(AsPairs(AssociateTimestamps(ref, est, 0.01)), (Pairs{{0, 0}, {2, 2}}));
  EXPECT_EQ(AsPairs(AssociateTimestamps(ref, est, 0.05)), (Pairs{{0, 0}, {1, 1}, {2, 2}}));
}

TEST(AssociateTimestamps, MaxDiffIsInclusive) {
  // 0.25 is exact in binary, so |0.75 - 0.5| == 0.25 exactly.
  EXPECT_EQ(AsPairs(AssociateTimestamps(Stamps({0.5, 9.0}), Stamps({0.75}), 0.25)), (Pairs{{0, 0}}));
  EXPECT_TRUE(AssociateTimestamps(Stamps({0.5, 9.0}), Stamps({0.75}), 0.2499).empty());
}

TEST(AssociateTimestamps, TiesTakeTheFirstStamp) {
  EXPECT_EQ(AsPairs(AssociateTimestamps(Stamps({0.0, 1.0}), Stamps({0.5}), 0.5)), (Pairs{{0, 0}}));
}

TEST(AssociateTimestamps, LongerStampMayBeUsedTwice) {
  // As in evo: two estimate stamps near the same reference stamp both pair with it.
  EXPECT_EQ(AsPairs(AssociateTimestamps(Stamps({0, 1, 2, 3, 4}), Stamps({0.001, 0.002}), 0.01)),
            (Pairs{{0, 0}, {0, 1}}));
}

TEST(AssociateTimestamps, EqualLengthsIterateOverTheEstimate) {
  // With equal lengths evo treats the reference as the longer one.
  const Trajectory ref = Stamps({0.0, 0.001, 10.0});
  const Trajectory est = Stamps({0.0004, 0.0006, 20.0});
  EXPECT_EQ(AsPairs(AssociateTimestamps(ref, est, 0.01)), (Pairs{{0, 0}, {1, 1}}));
  // The longer estimate: iterate over the reference instead.
  EXPECT_EQ(AsPairs(AssociateTimestamps(Stamps({0.0, 10.0}), Stamps({0.0004, 0.0006, 20.0}), 0.01)),
            (Pairs{{0, 0}}));
}

TEST(AssociateTimestamps, OffsetUnsortedAndEmpty) {
  EXPECT_EQ(AsPairs(AssociateTimestamps(Stamps({0, 1, 2}), Stamps({100.0, 101.0}), 0.01, -100.0)),
            (Pairs{{0, 0}, {1, 1}}));
  EXPECT_EQ(AsPairs(AssociateTimestamps(Stamps({3, 1, 2, 0, 4}), Stamps({2.001}), 0.01)), (Pairs{{2, 0}}));
  EXPECT_TRUE(AssociateTimestamps(Stamps({}), Stamps({1.0}), 0.01).empty());
}

TEST(EvaluateTrajectory, FailsClearlyWhenNothingAssociates) {
  Trajectory ref, est;
  for (int i = 0; i < 5; ++i) {
    ref.push_back({double(i), SE3(Eigen::Quaterniond::Identity(), Vec3(i, i * i, 0))});
    est.push_back({100.0 + i, SE3()});
  }
  auto r = EvaluateTrajectory(ref, est);
  ASSERT_FALSE(r.ok());
  EXPECT_NE(r.status().message().find("no time stamps associate"), std::string::npos);
  TrajectoryEvalOptions bad;
  bad.rpe_delta_frames = 0;
  auto b = EvaluateTrajectory(ref, ref, bad);
  ASSERT_FALSE(b.ok());
  EXPECT_NE(b.status().message().find("rpe_delta_frames"), std::string::npos);
}

// ---- statistics, ATE, RPE -------------------------------------------------------

TEST(ComputeStatistics, KnownAnswer) {
  const ErrorStatistics s = ComputeStatistics({4.0, 1.0, 3.0, 2.0});
  EXPECT_EQ(s.count, 4u);
  EXPECT_DOUBLE_EQ(s.mean, 2.5);
  EXPECT_DOUBLE_EQ(s.median, 2.5);
  EXPECT_DOUBLE_EQ(s.rmse, std::sqrt(7.5));
  EXPECT_DOUBLE_EQ(s.std, std::sqrt(1.25));
  EXPECT_DOUBLE_EQ(s.min, 1.0);
  EXPECT_DOUBLE_EQ(s.max, 4.0);
  EXPECT_DOUBLE_EQ(ComputeStatistics({5.0, 1.0, 3.0}).median, 3.0);
}

TEST(ComputeAte, ConstantOffsetWithoutAndWithAlignment) {
  Trajectory ref, est;
  for (int i = 0; i < 10; ++i) {
    const Vec3 p(std::cos(0.5 * i), std::sin(0.5 * i), 0.1 * i);
    ref.push_back({double(i), SE3(Eigen::Quaterniond::Identity(), p)});
    est.push_back({double(i), SE3(Eigen::Quaterniond::Identity(), 0.5 * p + Vec3(0.3, 0.0, 0.4))});
  }
  auto none = ComputeAte(ref, est, AlignmentMode::kNone);
  ASSERT_TRUE(none.ok());
  EXPECT_GT(none->translation_m.rmse, 0.1);
  auto sim3 = ComputeAte(ref, est, AlignmentMode::kSim3);
  ASSERT_TRUE(sim3.ok());
  EXPECT_NEAR(sim3->translation_m.rmse, 0.0, 1e-9);
  EXPECT_NEAR(sim3->T_ref_est.scale(), 2.0, 1e-9);
  auto se3 = ComputeAte(ref, est, AlignmentMode::kSE3);
  ASSERT_TRUE(se3.ok());
  EXPECT_GT(se3->translation_m.rmse, 0.1);  // scale cannot be fixed rigidly
}

// Reference: 1 m straight steps. Estimate: 1.1 m steps and 1 degree of yaw per step.
void MakeDriftPair(Trajectory* ref, Trajectory* est, int n) {
  const SE3 ref_step(Eigen::Quaterniond::Identity(), Vec3(1.0, 0, 0));
  const SE3 est_step(ExpSO3(Vec3(0, 0, M_PI / 180.0)), Vec3(1.1, 0, 0));
  SE3 r, e;
  for (int i = 0; i < n; ++i) {
    ref->push_back({double(i), r});
    est->push_back({double(i), e});
    r = r * ref_step;
    e = e * est_step;
  }
}

TEST(ComputeRpe, ConstantDriftKnownAnswer) {
  Trajectory ref, est;
  MakeDriftPair(&ref, &est, 10);
  auto rpe = ComputeRpe(ref, est, 1);
  ASSERT_TRUE(rpe.ok()) << rpe.status().ToString();
  EXPECT_EQ(rpe->translation_m.count, 9u);
  EXPECT_NEAR(rpe->translation_m.rmse, 0.1, 1e-9);
  EXPECT_NEAR(rpe->translation_m.max, 0.1, 1e-9);
  EXPECT_NEAR(rpe->rotation_deg.mean, 1.0, 1e-9);
  EXPECT_NEAR(rpe->rotation_deg.std, 0.0, 1e-9);

  // delta 2: pairs (0,2), (2,4), (4,6), (6,8); two steps of the estimate.
  auto rpe2 = ComputeRpe(ref, est, 2);
  ASSERT_TRUE(rpe2.ok());
  EXPECT_EQ(rpe2->translation_m.count, 4u);
  const double c = std::cos(M_PI / 180.0), s = std::sin(M_PI / 180.0);
  const double expected = std::hypot(1.1 + 1.1 * c - 2.0, 1.1 * s);
  EXPECT_NEAR(rpe2->translation_m.mean, expected, 1e-9);
  EXPECT_NEAR(rpe2->rotation_deg.mean, 2.0, 1e-9);

  EXPECT_FALSE(ComputeRpe(ref, est, 10).ok());  // too few poses
}

TEST(EvaluateTrajectory, RpeUsesAlignedEstimate) {
  // A half-scale copy of a helix: after Sim(3) alignment both ATE and RPE vanish.
  Trajectory ref, half;
  for (int i = 0; i < 20; ++i) {
    const SE3 T(ExpSO3(Vec3(0, 0, 0.3 * i)), Vec3(std::cos(0.3 * i), std::sin(0.3 * i), 0.05 * i));
    ref.push_back({double(i), T});
    half.push_back({double(i), Sim3(0.5, SE3()).TransformPose(T)});
  }
  TrajectoryEvalOptions options;
  options.alignment = AlignmentMode::kNone;
  auto none = EvaluateTrajectory(ref, half, options);
  ASSERT_TRUE(none.ok());
  EXPECT_GT(none->rpe.translation_m.mean, 0.1);
  options.alignment = AlignmentMode::kSim3;
  auto sim3 = EvaluateTrajectory(ref, half, options);
  ASSERT_TRUE(sim3.ok()) << sim3.status().ToString();
  EXPECT_NEAR(sim3->ate.T_ref_est.scale(), 2.0, 1e-9);
  EXPECT_NEAR(sim3->ate.translation_m.max, 0.0, 1e-9);
  EXPECT_NEAR(sim3->rpe.translation_m.max, 0.0, 1e-9);
  EXPECT_EQ(sim3->est_aligned.size(), half.size());
  EXPECT_EQ(sim3->est_matched_aligned.size(), sim3->pairs.size());
}

TEST(EvaluateTrajectory, CollinearEstimateCannotBeAligned) {
  Trajectory ref, drifting;
  MakeDriftPair(&ref, &drifting, 10);  // the reference is a straight line
  const Trajectory est = ref;
  TrajectoryEvalOptions options;
  options.alignment = AlignmentMode::kSE3;
  auto e = EvaluateTrajectory(ref, est, options);
  ASSERT_FALSE(e.ok());
  EXPECT_NE(e.status().message().find("degenerate"), std::string::npos);
}

}  // namespace
}  // namespace tandem::eval
