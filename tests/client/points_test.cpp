#include "tandem/vo/points.h"

#include <gtest/gtest.h>

#include "vo_test_scene.h"

namespace tandem::vo {
namespace {

TEST(voPoints, SelectionReachesTargetAndSpreads) {
  const auto seq = testing::RenderTestSequence(21, 1);
  const FramePyramid f = FramePyramid::Build(SmoothBinomial3(seq.frames[0].gray), seq.camera, 5);
  PointSelectorOptions opt;
  ASSERT_TRUE(opt.Validate().ok());
  const auto pts = SelectPoints(f, opt);
  EXPECT_GT(pts.size(), 0.7 * opt.target_points);
  EXPECT_LT(pts.size(), 1.4 * opt.target_points);
  // Spread: every quarter of the image holds points.
  int quads[4] = {0, 0, 0, 0};
  for (const auto& p : pts) quads[(p.x() > 320) + 2 * (p.y() > 240)]++;
  for (int q : quads) EXPECT_GT(q, int(pts.size()) / 10);
  // A flat image yields nothing.
  const FramePyramid flat = FramePyramid::Build(ImageF(640, 480, 100.0f), seq.camera, 5);
  EXPECT_TRUE(SelectPoints(flat, opt).empty());
}

TEST(voPoints, EpipolarSearchConvergesToTrueDepth) {
  const auto seq = testing::RenderTestSequence(22, 7);
  const FramePyramid host = FramePyramid::Build(SmoothBinomial3(seq.frames[0].gray), seq.camera, 5);
  const auto pts = SelectPoints(host, PointSelectorOptions{});
  TracerOptions opt;
  std::vector<ImmaturePoint> ims;
  std::vector<float> truth;
  for (const auto& p : pts) {
    ImmaturePoint ip;
    const float d = seq.frames[0].depth(int(p.x()), int(p.y()));
    if (!IsValidDepth(d) || !ip.Init(host, p.x(), p.y())) continue;
    ims.push_back(ip);
    truth.push_back(1.0f / d);
  }
  ASSERT_GT(ims.size(), 500u);
  for (int k = 2; k <= 6; k += 2) {
    const FramePyramid f = FramePyramid::Build(SmoothBinomial3(seq.frames[k].gray), seq.camera, 5);
    const SE3 T_fh = seq.frames[k].T_world_cam.inverse() * seq.frames[0].T_world_cam;
    for (auto& ip : ims) TracePoint(&ip, seq.camera, f, T_fh, {}, opt);
  }
  int activatable = 0, correct = 0;
  for (size_t i = 0; i < ims.size(); ++i) {
    if (!ims[i].CanActivate(opt)) continue;
    ++activatable;
    if (std::abs(ims[i].idepth() - truth[i]) < 0.1f * truth[i]) ++correct;
  }
  EXPECT_GT(activatable, int(ims.size()) / 4);
  EXPECT_GT(correct, 0.85 * activatable) << correct << " of " << activatable;
}

}  // namespace
}  // namespace tandem::vo
