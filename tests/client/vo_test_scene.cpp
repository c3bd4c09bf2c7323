#include "vo_test_scene.h"

#include <gtest/gtest.h>

#include "tandem/render/photometric.h"
#include "tandem/render/renderer.h"
#include "tandem/render/scene.h"
#include "tandem/render/sequence.h"
#include "tandem/render/trajectory.h"

namespace tandem::vo::testing {

namespace {

// `scene` (of `seed`) rendered at `poses` with `opt`'s camera and
// photometric effects (all off by default).
TestSequence Render(const render::Scene& scene, uint64_t seed, const std::vector<SE3>& poses,
                    const render::SequenceOptions& opt, double fps) {
  TestSequence seq;
  seq.camera = opt.camera;
  render::RenderOptions ro;
  ro.compute_gray = true;
  render::Renderer renderer(scene, opt.camera, ro);
  const int n = int(poses.size());
  const auto gains = render::GenerateExposureGains(opt.photometric, n, fps, seed);
  for (int i = 0; i < n; ++i) {
    const render::PhotometricParams pp = render::FrameParams(opt.photometric, gains[size_t(i)], seed, i);
    render::RenderedFrame f = renderer.Render(poses[size_t(i)], pp);
    seq.frames.push_back({std::move(f.gray), std::move(f.depth), poses[size_t(i)], i / fps});
  }
  return seq;
}

}  // namespace

TestSequence RenderTestSequence(uint64_t seed, int num_frames, bool photometric) {
  render::SequenceOptions opt;
  opt.trajectory.num_frames = num_frames;
  if (photometric) opt.photometric = render::PhotometricPreset();
  auto scene = render::GenerateScene(opt.scene, seed);
  EXPECT_TRUE(scene.ok()) << scene.status().ToString();
  if (!scene.ok()) return TestSequence{opt.camera, {}};
  auto poses = render::GenerateTrajectory(*scene, opt.trajectory, seed);
  EXPECT_TRUE(poses.ok()) << poses.status().ToString();
  if (!poses.ok()) return TestSequence{opt.camera, {}};
  return Render(*scene, seed, *poses, opt, opt.trajectory.fps);
}

TestSequence RenderAtPoses(uint64_t seed, const std::vector<SE3>& poses, double fps) {
  const render::SequenceOptions opt;
  auto scene = render::GenerateScene(opt.scene, seed);
  EXPECT_TRUE(scene.ok()) << scene.status().ToString();
  if (!scene.ok()) return TestSequence{opt.camera, {}};
  return Render(*scene, seed, poses, opt, fps);
}

double TranslationError(const SE3& a, const SE3& b) { return (a.translation() - b.translation()).norm(); }
double RotationErrorDeg(const SE3& a, const SE3& b) { return RotationAngle(a.inverse() * b) * 180.0 / M_PI; }

}  // namespace tandem::vo::testing
