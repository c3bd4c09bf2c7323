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

// How ground-truth dense depth (the stand-in for the server's ray-cast) is
// handed to the VO.
enum class DenseFeed {
  kNone,
  kProvider,  // synchronous provider: the keyframe's own depth when its reference is built
  kLate,      // SetDenseDepth with the render pose, `latency` keyframes after the keyframe was emitted
};

RunOutput RunVo(const testing::TestSequence& seq, VoOptions opt, DenseFeed feed, PhotometricCalibration calib = {},
                int latency = 1, int stride = 1) {
  opt.verbose = false;
  auto vo = VisualOdometry::Create(seq.camera, opt, std::move(calib));
  EXPECT_TRUE(vo.ok()) << vo.status().ToString();
  RunOutput out;
  if (!vo.ok()) return out;
  VisualOdometry* v = vo->get();
  // Called on the mapper thread; the late maps are handed in from here, so
  // offline runs stay repeatable (the mapper takes them before its next job).
  (*vo)->SetKeyframeCallback([&out, &seq, feed, latency, v](const KeyframeMessage& m) {
    out.messages.push_back(m);
    if (feed != DenseFeed::kLate || int(out.messages.size()) <= latency) return;
    const KeyframeMessage& old = out.messages[out.messages.size() - 1 - size_t(latency)];
    DepthMap d = ScaleDepthToSparse(seq.frames[old.frame_index].depth, old.sparse_depth);
    // The server renders at the pose it was sent (the message's).
    if (!d.empty()) v->SetDenseDepth(old.keyframe_id, old.T_world_cam, std::move(d));
  });
  if (feed == DenseFeed::kProvider)
    (*vo)->SetDenseDepthProvider([&seq](const KeyframeMessage& m) {
      return ScaleDepthToSparse(seq.frames[m.frame_index].depth, m.sparse_depth);
    });
  for (size_t i = 0; i < seq.frames.size(); i += size_t(stride))
    (*vo)->AddFrame(seq.frames[i].gray, seq.frames[i].timestamp, 0.0, i);
  (*vo)->Finish();
  out.est = (*vo)->FrameTrajectory();
  out.stats = (*vo)->stats();
  return out;
}

RunOutput RunVo(const testing::TestSequence& seq, VoOptions opt, bool dense_gt, PhotometricCalibration calib = {}) {
  return RunVo(seq, opt, dense_gt ? DenseFeed::kProvider : DenseFeed::kNone, std::move(calib));
}

// Seed 1, 120 frames, in-memory rendering: measured 1.9 mm (Ceres) and
// 1.8 mm (own LM) over all 120 poses, the initialisation frames included
// (0.94 mm over the 107 poses after it before they got poses); bound 2x.
constexpr double kSeed1Bound = 0.004;
// Seed 3 photometric, 120 frames: measured 15.0 mm; bound 2x.
constexpr double kSeed3PhotometricBound = 0.03;

double Ate(const testing::TestSequence& seq, const Trajectory& est) {
  Trajectory gt;
  for (const auto& f : seq.frames) gt.push_back({f.timestamp, f.T_world_cam});
  if (est.size() < 3) return 1e9;
  auto ev = eval::EvaluateTrajectory(gt, est);
  EXPECT_TRUE(ev.ok()) << ev.status().ToString();
  return ev.ok() ? ev->ate.translation_m.rmse : 1e9;
}

TEST(voVisualOdometry, TracksSyntheticSequence) {
  const auto seq = testing::RenderTestSequence(1, 120);
  const RunOutput r = RunVo(seq, VoOptions{}, false);
  EXPECT_EQ(r.stats.resets, 0u);
  EXPECT_EQ(r.stats.init_failures, 0u);
  // Every frame has a pose, the initialisation frames included.
  EXPECT_EQ(r.est.size(), seq.frames.size());
  const double ate = Ate(seq, r.est);
  RecordProperty("ate_um", int(ate * 1e6));
  // Measured with the Ceres BA: see kSeed1Bound.
  EXPECT_LT(ate, kSeed1Bound) << "ATE " << ate;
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
// resets in 300 frames; seed 4 photometric: 4) and the one whose
// initialisation failed for 45 frames (seed 3 photometric: its start is
// mostly rotation), 120 frames each.
TEST(voVisualOdometry, TracksSeveralSeedsWithoutReset) {
  struct Case {
    uint64_t seed;
    bool photometric;
    double max_ate_m;
  };
  // Measured with the Ceres BA (offline runs are repeatable): seed 3
  // 29.6 mm, seed 4 photometric 2.2 mm, seed 3 photometric 15.0 mm; bounds
  // about 2x.
  for (const Case& c : {Case{3, false, 0.06}, Case{4, true, 0.005}, Case{3, true, kSeed3PhotometricBound}}) {
    const auto seq = testing::RenderTestSequence(c.seed, 120, c.photometric);
    PhotometricCalibration calib;
    if (c.photometric)
      calib = PhotometricCalibration::FromGammaAndCos4(2.2, 0.3, seq.camera.width, seq.camera.height, seq.camera.fx,
                                                       seq.camera.cx, seq.camera.cy)
                  .value();
    const RunOutput r = RunVo(seq, VoOptions{}, false, calib);
    EXPECT_EQ(r.stats.resets, 0u) << "seed " << c.seed;
    EXPECT_EQ(r.stats.init_failures, 0u) << "seed " << c.seed;
    EXPECT_GT(r.est.size(), 110u) << "seed " << c.seed;
    const double ate = Ate(seq, r.est);
    std::printf("seed %d%s: ATE %.4f m, %zu poses, %zu keyframes\n", int(c.seed), c.photometric ? " photometric" : "",
                ate, r.est.size(), r.stats.keyframes);
    EXPECT_LT(ate, c.max_ate_m) << "seed " << c.seed;
  }
}

// Offline runs are repeatable (the tracker takes a new keyframe's
// reference at a fixed frame; Ceres' elimination order does not depend on
// heap addresses): two runs give the same trajectory to the last bit.
TEST(voVisualOdometry, OfflineRunsAreRepeatable) {
  const auto seq = testing::RenderTestSequence(2, 60);
  const RunOutput a = RunVo(seq, VoOptions{}, false);
  const RunOutput b = RunVo(seq, VoOptions{}, false);
  ASSERT_EQ(a.est.size(), b.est.size());
  ASSERT_GT(a.est.size(), 40u);
  for (size_t i = 0; i < a.est.size(); ++i) {
    EXPECT_EQ(a.est[i].timestamp, b.est[i].timestamp);
    EXPECT_EQ((a.est[i].T_world_cam.translation() - b.est[i].T_world_cam.translation()).norm(), 0.0) << "pose " << i;
  }
}

// The Ceres BA (default) and the own Levenberg-Marquardt reach the same
// accuracy on the same sequence (seed 1: 1.9 and 1.8 mm).
TEST(voVisualOdometry, CeresAndOwnSolverAgree) {
  const auto seq = testing::RenderTestSequence(1, 120);
  VoOptions opt;
  opt.window.solver = BaSolver::kCeres;
  const RunOutput ceres = RunVo(seq, opt, false);
  opt.window.solver = BaSolver::kOwnLm;
  const RunOutput lm = RunVo(seq, opt, false);
  const double ate_ceres = Ate(seq, ceres.est), ate_lm = Ate(seq, lm.est);
  std::printf("ATE ceres %.4f m, own LM %.4f m\n", ate_ceres, ate_lm);
  EXPECT_EQ(ceres.stats.resets + lm.stats.resets, 0u);
  EXPECT_LT(ate_ceres, kSeed1Bound);
  EXPECT_LT(ate_lm, kSeed1Bound);
}

TEST(voVisualOdometry, RejectsUnknownSolverName) {
  EXPECT_TRUE(ParseBaSolver("ceres").ok());
  const auto bad = ParseBaSolver("gauss");
  ASSERT_FALSE(bad.ok());
  EXPECT_NE(bad.status().message().find("gauss"), std::string::npos) << bad.status().message();
}

void PrintDense(const char* label, const RunOutput& r, double ate) {
  const VoStats& s = r.stats;
  const double refs = double(std::max<size_t>(1, s.references_built));
  std::printf("%-28s ATE %.5f m, %zu poses, %zu keyframes, %zu resets | ref px sparse %.0f dense %.0f | dense in %zu "
              "dropped %zu own %zu warped %zu rebuilds %zu (%.1f ms) | active %.0f/kf | tracking %.2f ms/frame (CPU %.2f)\n",
              label, ate, r.est.size(), s.keyframes, s.resets, double(s.reference_sparse_px_total) / refs,
              double(s.reference_dense_px_total) / refs, s.dense_maps_in, s.dense_maps_dropped, s.dense_same_keyframe,
              s.dense_warped, s.reference_rebuilds,
              s.reference_rebuild_ms_total / double(std::max<size_t>(1, s.reference_rebuilds)),
              double(s.active_points_total) / double(std::max<size_t>(1, s.keyframes)),
              s.tracking_ms_total / double(std::max<size_t>(1, s.frames_tracked)),
              s.tracking_cpu_ms_total / double(std::max<size_t>(1, s.frames_tracked)));
}

// The dense path is alive at normal speed: references track with dense
// pixels, late maps are warped, and the accuracy stays that of sparse-only
// (seed 1, 100 frames: measured sparse 1.81 mm, combined 1.96 mm with the
// provider, 1.94 mm one keyframe late; the BA, not the tracker, sets it).
TEST(voVisualOdometry, DenseGroundTruthDepthReachesTheTracker) {
  const auto seq = testing::RenderTestSequence(1, 100);
  VoOptions opt;
  const RunOutput sparse = RunVo(seq, opt, DenseFeed::kNone);
  opt.depth_mode = DepthMode::kCombined;
  const RunOutput provider = RunVo(seq, opt, DenseFeed::kProvider);
  const RunOutput late = RunVo(seq, opt, DenseFeed::kLate, {}, 1);
  PrintDense("sparse", sparse, Ate(seq, sparse.est));
  PrintDense("combined, provider", provider, Ate(seq, provider.est));
  PrintDense("combined, 1 keyframe late", late, Ate(seq, late.est));
  EXPECT_EQ(sparse.stats.reference_dense_px_total, 0u);
  EXPECT_GT(provider.stats.reference_dense_px_total, 0u);
  EXPECT_GT(late.stats.dense_warped, 0u);
  EXPECT_EQ(late.stats.dense_same_keyframe, 0u);
  EXPECT_GT(late.stats.reference_rebuilds, 0u);
  EXPECT_LT(Ate(seq, provider.est), kSeed1Bound);
  EXPECT_LT(Ate(seq, late.est), kSeed1Bound);
}

// What the dense buffer is for: fast motion. Every third frame of seed 3
// (80 frames, 3x the motion per frame). Measured (offline runs are
// repeatable): sparse-only loses tracking (1 reset, ATE 0.61 m); combined
// with ground-truth dense depth keeps it, ATE 7.4 mm when each keyframe has
// its own depth (provider) and 8.7 mm when the depth arrives one keyframe
// late and is warped (stride 4: 0.63 m with a reset vs 11.2 / 45 mm).
// Bounds about 2x the measured combined ATE; a dead dense path tracks like
// sparse-only and fails them.
TEST(voVisualOdometry, DenseDepthKeepsTrackingUnderFastMotion) {
  const auto seq = testing::RenderTestSequence(3, 240);
  VoOptions opt;
  const RunOutput sparse = RunVo(seq, opt, DenseFeed::kNone, {}, 1, 3);
  opt.depth_mode = DepthMode::kCombined;
  const RunOutput provider = RunVo(seq, opt, DenseFeed::kProvider, {}, 1, 3);
  const RunOutput late = RunVo(seq, opt, DenseFeed::kLate, {}, 1, 3);
  const double ate_sparse = Ate(seq, sparse.est), ate_provider = Ate(seq, provider.est), ate_late = Ate(seq, late.est);
  PrintDense("sparse", sparse, ate_sparse);
  PrintDense("combined, provider", provider, ate_provider);
  PrintDense("combined, 1 keyframe late", late, ate_late);
  RecordProperty("ate_sparse_um", int(std::min(ate_sparse, 1e3) * 1e6));
  RecordProperty("ate_provider_um", int(ate_provider * 1e6));
  RecordProperty("ate_late_um", int(ate_late * 1e6));
  EXPECT_EQ(provider.stats.resets, 0u);
  EXPECT_EQ(late.stats.resets, 0u);
  EXPECT_GT(late.stats.dense_warped, 0u);
  EXPECT_LT(ate_provider, 0.015);
  EXPECT_LT(ate_late, 0.02);
  // Measurably better than sparse-only (measured 0.012x).
  EXPECT_LT(ate_provider, 0.5 * ate_sparse);
  EXPECT_LT(ate_late, 0.5 * ate_sparse);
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
