#include "tandem/vo/coarse_tracker.h"

#include <gtest/gtest.h>

#include <cstdio>

#include "tandem/vo/dense_depth.h"
#include "tandem/vo/points.h"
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
  EXPECT_FLOAT_EQ(combined.depth(5, 5), 1.0f);  // the point's own pixel: sparse value
  EXPECT_EQ(combined.is_sparse(5, 5), 1);
  EXPECT_FLOAT_EQ(combined.depth(6, 6), 2.0f);  // beside it the dense value beats the dilated guess
  EXPECT_EQ(combined.is_sparse(6, 6), 0);
  EXPECT_FLOAT_EQ(combined.depth(8, 5), 2.0f);
  EXPECT_EQ(combined.is_sparse(8, 5), 0);
  // Where the dense map has a hole, the dilation still fills.
  DepthMap holed = dense;
  holed(6, 6) = 0.0f;
  EXPECT_FLOAT_EQ(MakeDepthBuffer(20, 10, {{5.0f, 5.0f, 1.0f}}, holed, DepthMode::kCombined).depth(6, 6), 1.0f);
  const DepthBuffer dn = MakeDepthBuffer(20, 10, {{5.0f, 5.0f, 1.0f}}, dense, DepthMode::kDense);
  EXPECT_FLOAT_EQ(dn.depth(5, 5), 2.0f);
  EXPECT_FALSE(ParseDepthMode("bogus").ok());
}

// Sparse VO-like depth of a keyframe: the point selector's pixels with their
// ground-truth depth (what a converged window would give).
std::vector<SparseDepthPoint> SparseFromGroundTruth(const FramePyramid& kf, const DepthMap& depth) {
  std::vector<SparseDepthPoint> sparse;
  for (const Eigen::Vector2f& p : SelectPoints(kf, PointSelectorOptions{})) {
    const float d = depth(int(p.x()), int(p.y()));
    if (IsValidDepth(d)) sparse.push_back({p.x(), p.y(), d});
  }
  return sparse;
}

// Pixel selection runs over the union of pixels with depth: a dense map adds
// pixels at every level (it used to add none at level 0, where dilated sparse
// pixels filled the cap first), and sparse pixels keep their values.
TEST(voCoarseTracker, CombinedBufferTracksWithDensePixelsAtEveryLevel) {
  const auto seq = RenderTestSequence(11, 1);
  TrackerOptions opt;
  const FramePyramid kf = FramePyramid::Build(SmoothBinomial3(seq.frames[0].gray), seq.camera, opt.pyramid_levels);
  const std::vector<SparseDepthPoint> sparse = SparseFromGroundTruth(kf, seq.frames[0].depth);
  ASSERT_GT(sparse.size(), 1000u);
  const int w = seq.camera.width, h = seq.camera.height;
  const TrackingReference sp = TrackingReference::Build(kf, MakeDepthBuffer(w, h, sparse, {}, DepthMode::kSparse), opt);
  const TrackingReference cb =
      TrackingReference::Build(kf, MakeDepthBuffer(w, h, sparse, seq.frames[0].depth, DepthMode::kCombined), opt);
  std::printf("level-0 pixels: sparse %zu; combined %zu sparse + %zu dense\n", sp.points(0).size(),
              cb.num_sparse_level0(), cb.num_dense_level0());
  EXPECT_EQ(sp.num_dense_level0(), 0u);
  EXPECT_LE(cb.points(0).size(), size_t(opt.max_points_per_level));
  // Measured: about half of the level-0 pixels come from the dense map.
  EXPECT_GT(cb.num_dense_level0(), cb.points(0).size() / 4);
  EXPECT_GT(cb.num_sparse_level0(), 0u);
  // Level 1 is at the cap with either buffer; the coarser ones gain pixels.
  for (int l = 1; l < cb.levels(); ++l) EXPECT_GE(cb.points(l).size(), sp.points(l).size()) << "level " << l;
  for (int l = 2; l < cb.levels(); ++l) EXPECT_GT(cb.points(l).size(), sp.points(l).size()) << "level " << l;
}

// A depth map rendered at one keyframe's pose, warped into a later
// keyframe's camera, matches that keyframe's own ground-truth depth where the
// surface is visible from both, and leaves the rest invalid.
TEST(voDenseDepth, WarpIntoNewerKeyframeMatchesItsDepth) {
  const auto seq = RenderTestSequence(1, 13);
  const PinholeCamera& cam = seq.camera;
  const DepthMap& source = seq.frames[0].depth;
  struct Counts {
    int matched = 0, valid = 0, target_pixels = 0, unseen = 0, unseen_filled = 0;
  };
  auto check = [&](int k, const SE3& T_target_source) {
    const DepthMap warped = WarpDepth(source, cam, T_target_source);
    const DepthMap& gt = seq.frames[k].depth;
    const SE3 T_source_target = (seq.frames[0].T_world_cam.inverse() * seq.frames[k].T_world_cam);
    Counts c;
    for (int y = 0; y < cam.height; ++y)
      for (int x = 0; x < cam.width; ++x) {
        if (!IsValidDepth(gt(x, y))) continue;
        ++c.target_pixels;
        // Seen from the source camera (2 px inside its image)?
        const Vec3 p = T_source_target * cam.Unproject(x, y, gt(x, y));
        const Eigen::Vector2d uv = cam.Project(p);
        const bool outside = p.z() <= 0 || uv.x() < -2 || uv.y() < -2 || uv.x() > cam.width + 1 || uv.y() > cam.height + 1;
        if (outside) ++c.unseen;
        if (!IsValidDepth(warped(x, y))) continue;
        ++c.valid;
        if (outside) ++c.unseen_filled;
        if (std::abs(warped(x, y) - gt(x, y)) < 0.01f * gt(x, y)) ++c.matched;
      }
    std::printf("frame %d: %d of %d warped pixels within 1 %% of the truth, %d of %d target pixels valid; %d unseen, "
                "%d of them filled\n",
                k, c.matched, c.valid, c.valid, c.target_pixels, c.unseen, c.unseen_filled);
    return c;
  };
  for (int k : {6, 12}) {
    const SE3 T_k_0 = seq.frames[k].T_world_cam.inverse() * seq.frames[0].T_world_cam;
    const Counts c = check(k, T_k_0);
    EXPECT_GT(c.matched, 0.97 * c.valid) << "frame " << k;
    EXPECT_GT(c.valid, 0.8 * c.target_pixels) << "frame " << k;
    EXPECT_LT(c.unseen_filled, 1 + c.unseen / 100) << "frame " << k;
    // Not warping (the stale map used as if rendered at frame k) is worse.
    const Counts stale = check(k, SE3());
    EXPECT_LT(stale.matched, c.matched) << "frame " << k;
  }
}

}  // namespace
}  // namespace tandem::vo


namespace tandem::vo {
namespace {

// Several motion hypotheses (DSO): the first guess (a stale constant-motion
// prediction) is far off, so Track from it alone fails or lands wrong; the
// hypothesis list with a reasonable second guess still converges, and
// reports which one won.
TEST(voCoarseTracker, AnotherHypothesisRecoversWhenTheFirstGuessIsFarOff) {
  const auto seq = RenderTestSequence(11, 5);
  TrackerOptions opt;
  const FramePyramid kf = FramePyramid::Build(SmoothBinomial3(seq.frames[0].gray), seq.camera, opt.pyramid_levels);
  const DepthBuffer buf = MakeDepthBuffer(seq.camera.width, seq.camera.height, {}, seq.frames[0].depth, DepthMode::kDense);
  const TrackingReference ref = TrackingReference::Build(kf, buf, opt);
  const FramePyramid f = FramePyramid::Build(SmoothBinomial3(seq.frames[4].gray), seq.camera, opt.pyramid_levels);
  const SE3 T_gt = seq.frames[4].T_world_cam.inverse() * seq.frames[0].T_world_cam;
  // Far off: 25 degrees of yaw and 40 cm sideways from the truth.
  const SE3 bad = SE3::Exp((Vec6() << 0.4, 0.0, 0.0, 0.0, 25.0 * M_PI / 180.0, 0.0).finished()) * T_gt;
  CoarseTracker tracker(opt);
  const TrackResult single = tracker.Track(ref, f, bad, {});
  const double single_t = testing::TranslationError(single.T_frame_ref, T_gt);
  const double single_r = testing::RotationErrorDeg(single.T_frame_ref, T_gt);
  std::printf("single hypothesis from the bad guess: ok %d, rmse %.1f, error %.1f mm %.2f deg\n", int(single.ok),
              single.rmse, 1e3 * single_t, single_r);
  EXPECT_TRUE(!single.ok || single_t > 0.05 || single_r > 2.0) << "the bad guess should not converge on its own";

  const TrackResult multi = tracker.TrackWithHypotheses(ref, f, {bad, SE3()}, {}, /*previous_rmse=*/-1.0);
  const double multi_t = testing::TranslationError(multi.T_frame_ref, T_gt);
  const double multi_r = testing::RotationErrorDeg(multi.T_frame_ref, T_gt);
  std::printf("hypotheses {bad, identity}: ok %d, won %d, rmse %.1f, error %.2f mm %.3f deg\n", int(multi.ok),
              multi.hypothesis, multi.rmse, 1e3 * multi_t, multi_r);
  ASSERT_TRUE(multi.ok);
  EXPECT_EQ(multi.hypothesis, 1);
  EXPECT_LT(multi_t, 0.005);
  EXPECT_LT(multi_r, 0.15);
  // The real hypothesis list (constant velocity first, then the others)
  // from a bad last motion: the same.
  const TrackResult dso = tracker.TrackWithHypotheses(
      ref, f, MotionHypotheses(SE3(), SE3::Exp((Vec6() << 0.4, 0, 0, 0, 25.0 * M_PI / 180.0, 0).finished())), {}, -1.0);
  std::printf("MotionHypotheses from a bad last motion: ok %d, won %d, error %.2f mm\n", int(dso.ok), dso.hypothesis,
              1e3 * testing::TranslationError(dso.T_frame_ref, T_gt));
  ASSERT_TRUE(dso.ok);
  EXPECT_GT(dso.hypothesis, 0);
  EXPECT_LT(testing::TranslationError(dso.T_frame_ref, T_gt), 0.005);
}

}  // namespace
}  // namespace tandem::vo
