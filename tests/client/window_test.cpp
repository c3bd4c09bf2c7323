// Unit tests of the sliding window: the marginalization prior (what it
// holds after a keyframe leaves, and that the optimization uses it) and
// DSO's keyframe marginalization rules, on windows built by hand.
#include "tandem/vo/window.h"

#include <gtest/gtest.h>

#include <cmath>
#include <cstdio>
#include <random>

#include <Eigen/Eigenvalues>

#include "tandem/vo/points.h"
#include "vo_test_scene.h"

namespace tandem::vo {
namespace {

// A keyframe of a rendered frame at its ground-truth pose, with up to
// `max_points` active points at their ground-truth inverse depths.
std::unique_ptr<Keyframe> MakeKeyframe(const testing::TestSequence& seq, int frame, int id, size_t max_points) {
  auto kf = std::make_unique<Keyframe>();
  kf->id = id;
  kf->frame_index = size_t(frame);
  kf->timestamp = seq.frames[frame].timestamp;
  kf->image = seq.frames[frame].gray;
  kf->pyramid = FramePyramid::Build(SmoothBinomial3(seq.frames[frame].gray), seq.camera, 5);
  kf->SetPose(seq.frames[frame].T_world_cam);
  const DepthMap& depth = seq.frames[frame].depth;
  PointSelectorOptions po;
  for (const Eigen::Vector2f& uv : SelectPoints(kf->pyramid, po)) {
    if (kf->points.size() >= max_points) break;
    ImmaturePoint ip;
    if (!ip.Init(kf->pyramid, uv.x(), uv.y())) continue;
    const float d = depth(int(std::lround(uv.x())), int(std::lround(uv.y())));
    if (!(d > 0.05f)) continue;
    ActivePoint p;
    p.u = ip.u;
    p.v = ip.v;
    p.color = ip.color;
    p.weight = ip.weight;
    p.idepth = 1.0 / d;
    kf->points.push_back(p);
  }
  return kf;
}

// The prior's energy at the keyframes' current estimates, as documented in
// window.h: E = 0.5 dx^T H dx + b^T dx, dx = [Log(T0^-1 T), a - a0, b - b0].
double PriorEnergy(const Window& w) {
  const MarginalizationPrior& p = w.prior();
  Eigen::VectorXd dx(8 * p.keyframe_ids.size());
  for (size_t k = 0; k < p.keyframe_ids.size(); ++k) {
    const Keyframe* kf = nullptr;
    for (const auto& f : w.keyframes())
      if (f->id == p.keyframe_ids[k]) kf = f.get();
    EXPECT_NE(kf, nullptr);
    dx.segment<6>(8 * k) = (p.T0[k].inverse() * kf->T_world_cam()).Log();
    dx[8 * k + 6] = kf->light[0] - p.light0[k].a;
    dx[8 * k + 7] = kf->light[1] - p.light0[k].b;
  }
  return 0.5 * dx.dot(p.H * dx) + p.b.dot(dx);
}

// Rigid shift of the window after marginalization (20 LM iterations):
// measured error 34.4 mm -> 13.4 mm (ratio 0.39) and prior energy 5.97e4 ->
// -1.7e4; bounds with margin. Unchanged (ratio 1) if the prior held nothing.
constexpr double kShiftErrorRatio = 0.6, kShiftEnergyRatio = 0.25;

// Five keyframes of seed 1 (frames 0, 3, ..., 12) at ground truth, 1200
// points each at ground-truth depth; the oldest is marginalized. Measured:
// H 32x32, asymmetry 6e-16 (relative), eigenvalues in [-1.4e-5, 3.1e11]
// (rank 31 at 1e-9 relative), H^-1 b step 0.57 mm, 8 random perturbations
// of one keyframe (2 mm, 0.1 deg) cost >= 4.1e4.
TEST(voWindow, MarginalizationPriorIsPsdInformativeAndUsedByTheOptimization) {
  const auto seq = testing::RenderTestSequence(1, 13);
  ASSERT_EQ(seq.frames.size(), 13u);
  WindowOptions wo;
  wo.max_iterations = 20;  // the gauge direction converges slowly under LM damping
  Window w(wo);
  for (int i = 0; i < 5; ++i) {
    auto kf = MakeKeyframe(seq, 3 * i, i, 1200);
    ASSERT_GT(kf->points.size(), 500u);
    kf->energy_threshold = wo.outlier_energy;
    w.Add(std::move(kf));
  }
  // Before: only the gauge anchor on keyframe 0.
  ASSERT_EQ(w.prior().keyframe_ids, std::vector<int>{0});

  std::unique_ptr<Keyframe> gone = w.Marginalize(0);
  ASSERT_NE(gone, nullptr);
  EXPECT_EQ(gone->id, 0);
  ASSERT_EQ(w.keyframes().size(), 4u);
  const MarginalizationPrior& prior = w.prior();
  ASSERT_FALSE(prior.empty());
  EXPECT_EQ(prior.keyframe_ids, (std::vector<int>{1, 2, 3, 4}));
  ASSERT_EQ(prior.H.rows(), 32);
  ASSERT_EQ(prior.H.cols(), 32);
  ASSERT_EQ(prior.b.size(), 32);
  ASSERT_TRUE(prior.H.allFinite());
  ASSERT_TRUE(prior.b.allFinite());
  for (const auto& kf : w.keyframes()) EXPECT_TRUE(kf->has_linearization_point);

  // Symmetric positive semi-definite, with rank.
  const double hmax = prior.H.cwiseAbs().maxCoeff();
  const double asym = (prior.H - prior.H.transpose()).cwiseAbs().maxCoeff() / hmax;
  Eigen::SelfAdjointEigenSolver<Eigen::MatrixXd> es(0.5 * (prior.H + prior.H.transpose()));
  const Eigen::VectorXd ev = es.eigenvalues();
  int rank = 0;
  for (int i = 0; i < ev.size(); ++i) rank += ev[i] > 1e-9 * ev.maxCoeff();
  std::printf("prior: |H|max %.3g, asym %.3g, eig min %.3g max %.3g, rank %d\n", hmax, asym, ev.minCoeff(),
              ev.maxCoeff(), rank);
  EXPECT_LT(asym, 1e-9);
  EXPECT_GT(ev.minCoeff(), -1e-9 * ev.maxCoeff());
  EXPECT_GE(rank, 24);  // at least the 4 x 6 pose dimensions: keyframe 0 was fixed by the anchor

  // At the linearization point (ground truth, noise-free rendering) the
  // prior's gradient is ~0: the step it alone would take is sub-millimetre.
  EXPECT_NEAR(PriorEnergy(w), 0.0, 1e-9);
  const Eigen::VectorXd step = es.eigenvectors() *
                               (es.eigenvectors().transpose() * prior.b).cwiseQuotient(ev.cwiseMax(1e-9 * ev.maxCoeff()));
  double max_step_t = 0;
  for (int k = 0; k < 4; ++k) max_step_t = std::max(max_step_t, step.segment<3>(8 * k).norm());
  std::printf("prior: |b| %.3g, largest translation step of H^-1 b %.3g m\n", prior.b.norm(), max_step_t);
  EXPECT_LT(max_step_t, 2e-3);

  // Moving a remaining keyframe away from its linearization point costs energy.
  std::mt19937 rng(5);
  std::normal_distribution<double> n01(0.0, 1.0);
  std::vector<std::array<double, 7>> pose_gt;
  for (const auto& kf : w.keyframes()) pose_gt.push_back(kf->pose);
  double min_energy = 1e300;
  for (int trial = 0; trial < 8; ++trial) {
    Keyframe& kf = *w.keyframes()[size_t(trial % 4)];
    Vec6 d;
    for (int i = 0; i < 3; ++i) d[i] = 0.002 * n01(rng);                 // ~2 mm
    for (int i = 3; i < 6; ++i) d[i] = 0.1 * M_PI / 180.0 * n01(rng);     // ~0.1 deg
    kf.SetPose(kf.T_world_cam() * SE3::Exp(d));
    const double e = PriorEnergy(w);
    min_energy = std::min(min_energy, e);
    EXPECT_GT(e, 0.0) << "trial " << trial;
    kf.pose = pose_gt[size_t(trial % 4)];
  }
  std::printf("prior: smallest energy of 8 random single-keyframe perturbations %.3g\n", min_energy);
  EXPECT_GT(min_energy, 1e3);

  // The gauge travels with the prior: a rigid shift of the whole remaining
  // window (its points are hosted in it and move along) leaves every
  // photometric residual as it was; only the prior sees it, and the
  // optimization must bring the window back towards the linearization point.
  const SE3 shift = SE3::Exp((Vec6() << 0.02, -0.015, 0.01, 0.004, -0.003, 0.002).finished());
  for (const auto& kf : w.keyframes()) kf->SetPose(shift * kf->T_world_cam());
  const double e_shift = PriorEnergy(w);
  auto mean_error = [&] {
    double s = 0;
    for (const auto& kf : w.keyframes()) s += testing::TranslationError(kf->T_world_cam(), seq.frames[kf->frame_index].T_world_cam);
    return s / double(w.keyframes().size());
  };
  const double err_before = mean_error();
  const OptimizationStats st = w.Optimize();
  const double err_after = mean_error();
  const double e_after = PriorEnergy(w);
  std::printf("rigid shift: prior energy %.3g -> %.3g, mean keyframe error %.2f mm -> %.2f mm (%d it, rolled back %d)\n",
              e_shift, e_after, 1e3 * err_before, 1e3 * err_after, st.iterations, int(st.rolled_back));
  EXPECT_GT(e_shift, 1e3);
  EXPECT_FALSE(st.rolled_back);
  EXPECT_GT(err_before, 0.02);
  // Without the prior's information nothing would pull the window back
  // (error unchanged); measured: see the commit.
  EXPECT_LT(err_after, kShiftErrorRatio * err_before);
  EXPECT_LT(e_after, kShiftEnergyRatio * e_shift);
}

// A window of bare keyframes (poses, brightness, points; no images) for the
// selection rules. Points sit 2 m in front of their host, in a grid.
std::unique_ptr<Keyframe> BareKeyframe(int id, const Vec3& position, double log_a = 0.0) {
  auto kf = std::make_unique<Keyframe>();
  kf->id = id;
  PinholeCamera c;
  c.fx = c.fy = 500;
  c.cx = 319.5;
  c.cy = 239.5;
  c.width = 640;
  c.height = 480;
  kf->pyramid.camera = {c};
  kf->SetPose(SE3(Eigen::Quaterniond::Identity(), position));
  kf->light = {log_a, 0.0};
  for (int y = 60; y < c.height - 60; y += 40)
    for (int x = 60; x < c.width - 60; x += 40) {
      ActivePoint p;
      p.u = float(x);
      p.v = float(y);
      p.idepth = 0.5;
      kf->points.push_back(p);
    }
  return kf;
}

struct Spec {
  Vec3 position;
  double log_a = 0.0;
  bool points_out_of_view = false;  // all its points behind the newest keyframe
};

std::vector<int> Select(const std::vector<Spec>& specs, int max_keyframes = 7) {
  WindowOptions wo;
  wo.max_keyframes = max_keyframes;
  Window w(wo);
  for (size_t i = 0; i < specs.size(); ++i) {
    auto kf = BareKeyframe(int(i), specs[i].position, specs[i].log_a);
    if (specs[i].points_out_of_view)
      for (ActivePoint& p : kf->points) p.idepth = 1.0 / 0.05;  // 5 cm in front: behind the newest, or off its image
    w.keyframes().push_back(std::move(kf));
  }
  return w.SelectForMarginalization();
}

TEST(voWindow, MarginalizationRules) {
  // Keyframes along the optical axis (z), 10 cm apart, all seeing their
  // points in the newest: a window below max size keeps everything.
  auto line = [](int n) {
    std::vector<Spec> s;
    for (int i = 0; i < n; ++i) s.push_back({Vec3(0, 0, 0.1 * i)});
    return s;
  };
  EXPECT_TRUE(Select(line(2)).empty());
  EXPECT_TRUE(Select(line(5)).empty());
  EXPECT_TRUE(Select(line(6)).empty());

  // Few points visible in the newest: that keyframe leaves.
  {
    auto s = line(5);
    s[1].points_out_of_view = true;
    EXPECT_EQ(Select(s), std::vector<int>{1});
  }
  // A large brightness change to the newest (exp(-0.5) = 0.61 < 0.7) ...
  {
    auto s = line(5);
    s[2].log_a = 0.5;
    EXPECT_EQ(Select(s), std::vector<int>{2});
    s[2].log_a = 0.2;  // ... but not a small one (exp(-0.2) = 0.82)
    EXPECT_TRUE(Select(s).empty());
  }
  // Never one of the newest two: the second newest, without visible points
  // and 1.0 darker, stays.
  {
    auto s = line(6);
    s[4].points_out_of_view = true;
    s[4].log_a = 1.0;
    EXPECT_TRUE(Select(s).empty());
    s[3].log_a = 1.0;  // the same on the third newest: it leaves
    EXPECT_EQ(Select(s), std::vector<int>{3});
  }
  // Never below four keyframes by these rules: a window of 5 with three bad
  // keyframes loses one (the oldest bad one), one of 4 loses none, one of 7
  // with four bad ones goes down to 4 (the distance rule is then not needed).
  {
    auto s = line(5);
    for (int i : {0, 1, 2}) s[i].points_out_of_view = true;
    EXPECT_EQ(Select(s), std::vector<int>{0});
    auto s4 = line(4);
    for (int i : {0, 1}) s4[i].points_out_of_view = true;
    EXPECT_TRUE(Select(s4).empty());
    auto s7 = line(7);
    for (int i : {0, 1, 2, 3}) s7[i].points_out_of_view = true;
    EXPECT_EQ(Select(s7), (std::vector<int>{0, 1, 2}));
  }
  // A full window (7), nothing else wrong: exactly one leaves, the one with
  // the worst distance score (far from the newest, close to the others),
  // not the oldest. Newest at the origin, the others ahead of it along the
  // optical axis (their points stay in its view); keyframe 3 and 5 are
  // 10 cm apart, 2 m away. Scores (window.cpp's formula): 5.08, 6.35, 7.06,
  // 18.25, 3.15 and 18.38 for the second newest, which must not be chosen.
  {
    const std::vector<Spec> s = {{Vec3(0.25, 0, 0.5)}, {Vec3(-0.25, 0, 0.8)}, {Vec3(0.25, 0, 1.0)},
                                 {Vec3(0, 0, 1.9)},    {Vec3(-0.25, 0, 0.2)}, {Vec3(0, 0, 2.0)},
                                 {Vec3(0, 0, 0)}};
    EXPECT_EQ(Select(s), std::vector<int>{3});
    // With room for 8 keyframes the window is not full: nobody leaves.
    EXPECT_TRUE(Select(s, 8).empty());
    // Evenly spaced along the axis (scores 17.7, 21.8, 21.1, 18.3, 13.8):
    // the second oldest leaves, as in DSO, where the oldest keyframe, the
    // farthest, is kept for the baseline it gives.
    EXPECT_EQ(Select(line(7)), std::vector<int>{1});
  }
}

}  // namespace
}  // namespace tandem::vo
