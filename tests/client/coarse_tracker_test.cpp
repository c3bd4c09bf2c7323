#include "tandem/vo/coarse_tracker.h"

#include <gtest/gtest.h>

#include "vo_test_scene.h"

namespace tandem::vo {
namespace {

using testing::RenderTestSequence;

TEST(voCoarseTracker, RecoversMotionWithGroundTruthDepth) {
  const auto seq = RenderTestSequence(/*seed=*/11, /*num_frames=*/9);
  ASSERT_EQ(seq.frames.size(), 9u);
  TrackerOptions opt;
  opt.max_points_per_level = 6000;  // the accuracy of dense tracking, not the real-time cap
  ASSERT_TRUE(opt.Validate().ok());
  const FramePyramid kf = FramePyramid::Build(SmoothBinomial3(seq.frames[0].gray), seq.camera, opt.pyramid_levels);
  const DepthBuffer buf = MakeDepthBuffer(seq.camera.width, seq.camera.height, {}, seq.frames[0].depth, DepthMode::kDense);
  const TrackingReference ref = TrackingReference::Build(kf, buf, opt);
  ASSERT_GT(ref.points(0).size(), 1000u);
  CoarseTracker tracker(opt);
  SE3 T_last;
  for (int k : {2, 4, 8}) {
    const FramePyramid f = FramePyramid::Build(SmoothBinomial3(seq.frames[k].gray), seq.camera, opt.pyramid_levels);
    const SE3 T_gt = seq.frames[k].T_world_cam.inverse() * seq.frames[0].T_world_cam;
    // Frame 8 starts from a constant-velocity guess (twice frame 4's motion).
    const TrackResult r = tracker.Track(ref, f, k == 8 ? T_last * T_last : SE3(), {});
    T_last = r.T_frame_ref;
    ASSERT_TRUE(r.ok) << "frame " << k;
    EXPECT_LT(testing::TranslationError(r.T_frame_ref, T_gt), 0.005) << "frame " << k;
    EXPECT_LT(testing::RotationErrorDeg(r.T_frame_ref, T_gt), 0.15) << "frame " << k;
    EXPECT_NEAR(r.transfer.alpha, 1.0, 0.08);
    EXPECT_GT(r.flow_px, 0.5);
    EXPECT_LT(r.rmse, 8.0);  // occlusion edges count as capped outliers
  }
}

TEST(voCoarseTracker, EstimatesBrightnessChange) {
  const auto seq = RenderTestSequence(12, 4);
  TrackerOptions opt;
  const FramePyramid kf = FramePyramid::Build(SmoothBinomial3(seq.frames[0].gray), seq.camera, opt.pyramid_levels);
  const DepthBuffer buf = MakeDepthBuffer(seq.camera.width, seq.camera.height, {}, seq.frames[0].depth, DepthMode::kDense);
  const TrackingReference ref = TrackingReference::Build(kf, buf, opt);
  ImageF darker = SmoothBinomial3(seq.frames[3].gray);
  for (float& v : darker.pixels()) v = 0.7f * v + 12.0f;
  const TrackResult r = CoarseTracker(opt).Track(ref, FramePyramid::Build(darker, seq.camera, opt.pyramid_levels), SE3(), {});
  ASSERT_TRUE(r.ok);
  EXPECT_NEAR(r.transfer.alpha, 0.7, 0.05);
  EXPECT_NEAR(r.transfer.beta, 12.0, 4.0);
  const SE3 T_gt = seq.frames[3].T_world_cam.inverse() * seq.frames[0].T_world_cam;
  EXPECT_LT(testing::TranslationError(r.T_frame_ref, T_gt), 0.005);
}

TEST(voCoarseTracker, SparseBufferKeepsSparsePointsAndDilates) {
  DepthMap dense(20, 10, 2.0f);
  const DepthBuffer sparse = MakeDepthBuffer(20, 10, {{5.0f, 5.0f, 1.0f}}, dense, DepthMode::kSparse);
  EXPECT_FLOAT_EQ(sparse.depth(5, 5), 1.0f);
  EXPECT_FLOAT_EQ(sparse.depth(6, 6), 1.0f);  // dilated
  EXPECT_FLOAT_EQ(sparse.depth(8, 5), 0.0f);
  const DepthBuffer combined = MakeDepthBuffer(20, 10, {{5.0f, 5.0f, 1.0f}}, dense, DepthMode::kCombined);
  EXPECT_FLOAT_EQ(combined.depth(5, 5), 1.0f);
  EXPECT_FLOAT_EQ(combined.depth(8, 5), 2.0f);
  EXPECT_EQ(combined.is_sparse(8, 5), 0);
  const DepthBuffer dn = MakeDepthBuffer(20, 10, {{5.0f, 5.0f, 1.0f}}, dense, DepthMode::kDense);
  EXPECT_FLOAT_EQ(dn.depth(5, 5), 2.0f);
  EXPECT_FALSE(ParseDepthMode("bogus").ok());
}

}  // namespace
}  // namespace tandem::vo
