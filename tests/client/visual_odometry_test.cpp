// End-to-end tests of the VO on rendered sequences and the static EuRoC
// frames. ATE bounds are set from measurements (see the commit message and
// the report) with a margin of about 2x.
#include "tandem/vo/visual_odometry.h"

#include <gtest/gtest.h>

#include <cstdio>

#include "tandem/dataset/dataset.h"
#include "tandem/eval/trajectory_metrics.h"
#include "test_utils.h"
#include "vo_test_scene.h"

namespace tandem::vo {
namespace {

struct RunOutput {
  Trajectory est;
  VoStats stats;
  std::vector<KeyframeMessage> messages;
};

RunOutput RunVo(const testing::TestSequence& seq, VoOptions opt, bool dense_gt, PhotometricCalibration calib = {}) {
  opt.verbose = false;
  auto vo = VisualOdometry::Create(seq.camera, opt, std::move(calib));
  EXPECT_TRUE(vo.ok()) << vo.status().ToString();
  RunOutput out;
  if (!vo.ok()) return out;
  (*vo)->SetKeyframeCallback([&out](const KeyframeMessage& m) { out.messages.push_back(m); });
  if (dense_gt)
    (*vo)->SetDenseDepthProvider([&seq](const KeyframeMessage& m) {
      return ScaleDepthToSparse(seq.frames[m.frame_index].depth, m.sparse_depth);
    });
  for (size_t i = 0; i < seq.frames.size(); ++i) (*vo)->AddFrame(seq.frames[i].gray, seq.frames[i].timestamp, 0.0, i);
  (*vo)->Finish();
  out.est = (*vo)->FrameTrajectory();
  out.stats = (*vo)->stats();
  return out;
}

double Ate(const testing::TestSequence& seq, const Trajectory& est) {
  Trajectory gt;
  for (const auto& f : seq.frames) gt.push_back({f.timestamp, f.T_world_cam});
  auto ev = eval::EvaluateTrajectory(gt, est);
  EXPECT_TRUE(ev.ok()) << ev.status().ToString();
  return ev.ok() ? ev->ate.translation_m.rmse : 1e9;
}

TEST(voVisualOdometry, TracksSyntheticSequence) {
  const auto seq = testing::RenderTestSequence(1, 120);
  const RunOutput r = RunVo(seq, VoOptions{}, false);
  EXPECT_EQ(r.stats.resets, 0u);
  EXPECT_GT(r.est.size(), 95u);
  const double ate = Ate(seq, r.est);
  RecordProperty("ate_um", int(ate * 1e6));
  // Measured 0.94 mm (seed 1, 120 frames, in-memory rendering; 42 mm before
  // the BA's robust residuals and persistent outliers); bound about 3x.
  EXPECT_LT(ate, 0.003) << "ATE " << ate;
  // The window messages: each has the newest keyframe last and at most 7 members.
  ASSERT_GT(r.messages.size(), 5u);
  for (const KeyframeMessage& m : r.messages) {
    ASSERT_FALSE(m.window.empty());
    EXPECT_EQ(m.window.back().keyframe_id, m.keyframe_id);
    EXPECT_LE(m.window.size(), 7u);
    EXPECT_EQ(m.image.width(), 640);
  }
  EXPECT_FALSE(r.messages.back().marginalized_ids.empty() && r.messages.size() > 8);
}

// Seeds that lost tracking before the pose re-expression fix (seed 3: 20
// resets in 300 frames; seed 4 photometric: 4), 120 frames each.
TEST(voVisualOdometry, TracksSeveralSeedsWithoutReset) {
  struct Case {
    uint64_t seed;
    bool photometric;
    double max_ate_m;
  };
  // Measured (offline runs are repeatable): seed 3 15.6 mm, seed 4
  // photometric 1.4 mm; bounds about 2.5x.
  for (const Case& c : {Case{3, false, 0.04}, Case{4, true, 0.004}}) {
    const auto seq = testing::RenderTestSequence(c.seed, 120, c.photometric);
    PhotometricCalibration calib;
    if (c.photometric)
      calib = PhotometricCalibration::FromGammaAndCos4(2.2, 0.3, seq.camera.width, seq.camera.height, seq.camera.fx,
                                                       seq.camera.cx, seq.camera.cy)
                  .value();
    const RunOutput r = RunVo(seq, VoOptions{}, false, calib);
    EXPECT_EQ(r.stats.resets, 0u) << "seed " << c.seed;
    EXPECT_GT(r.est.size(), 95u) << "seed " << c.seed;
    const double ate = Ate(seq, r.est);
    std::printf("seed %d%s: ATE %.4f m, %zu poses, %zu keyframes\n", int(c.seed), c.photometric ? " photometric" : "",
                ate, r.est.size(), r.stats.keyframes);
    EXPECT_LT(ate, c.max_ate_m) << "seed " << c.seed;
  }
}

TEST(voVisualOdometry, DenseGroundTruthDepthIsAtLeastAsAccurate) {
  const auto seq = testing::RenderTestSequence(1, 100);
  VoOptions opt;
  const double ate_sparse = Ate(seq, RunVo(seq, opt, false).est);
  opt.depth_mode = DepthMode::kCombined;
  const double ate_dense = Ate(seq, RunVo(seq, opt, true).est);
  RecordProperty("ate_sparse_mm", int(ate_sparse * 1000));
  RecordProperty("ate_combined_mm", int(ate_dense * 1000));
  // "At least as accurate", with 1 mm of slack for run-to-run noise.
  EXPECT_LE(ate_dense, ate_sparse + 0.001) << "sparse " << ate_sparse << " combined " << ate_dense;
}

TEST(voVisualOdometry, StaticEurocFramesGiveNoMotion) {
  TANDEM_REQUIRE_SHARED(dir, "euroc_v101_static30");
  auto ds = OpenDataset(dir);
  ASSERT_TRUE(ds.ok()) << ds.status().ToString();
  VoOptions opt;
  opt.verbose = false;
  // The initializer must refuse to initialise on a static camera...
  auto vo = VisualOdometry::Create((*ds)->camera(), opt);
  ASSERT_TRUE(vo.ok());
  for (size_t i = 0; i < (*ds)->size(); ++i) {
    auto f = (*ds)->Load(i);
    ASSERT_TRUE(f.ok());
    (*vo)->AddFrame(f->gray, f->timestamp, 0.0, i);
  }
  (*vo)->Finish();
  EXPECT_FALSE((*vo)->initialized());
  EXPECT_TRUE((*vo)->FrameTrajectory().empty());
  // ...and the tracker, given the first frame with a plane at 2 m as depth,
  // finds less than 1 cm of motion over all frames.
  auto first = (*ds)->Load(0);
  ASSERT_TRUE(first.ok());
  const PinholeCamera& cam = (*ds)->camera();
  const FramePyramid kf = FramePyramid::Build(SmoothBinomial3(first->gray), cam, 5);
  const TrackingReference ref =
      TrackingReference::Build(kf, MakeDepthBuffer(cam.width, cam.height, {}, DepthMap(cam.width, cam.height, 2.0f), DepthMode::kDense), opt.tracker);
  CoarseTracker tracker(opt.tracker);
  for (size_t i = 1; i < (*ds)->size(); ++i) {
    auto f = (*ds)->Load(i);
    ASSERT_TRUE(f.ok());
    const TrackResult r = tracker.Track(ref, FramePyramid::Build(SmoothBinomial3(f->gray), cam, 5), SE3(), {});
    ASSERT_TRUE(r.ok) << "frame " << i;
    EXPECT_LT(r.T_frame_ref.translation().norm(), 0.01) << "frame " << i;
    EXPECT_LT(RotationAngle(r.T_frame_ref) * 180 / M_PI, 0.2) << "frame " << i;
  }
}

}  // namespace
}  // namespace tandem::vo
