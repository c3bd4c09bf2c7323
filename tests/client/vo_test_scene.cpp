#include "vo_test_scene.h"

#include <gtest/gtest.h>

#include "tandem/render/photometric.h"
#include "tandem/render/renderer.h"
#include "tandem/render/scene.h"
#include "tandem/render/sequence.h"
#include "tandem/render/trajectory.h"

namespace tandem::vo::testing {

TestSequence RenderTestSequence(uint64_t seed, int num_frames, bool photometric) {
  render::SequenceOptions opt;
  opt.trajectory.num_frames = num_frames;
  if (photometric) opt.photometric = render::PhotometricPreset();
  TestSequence seq;
  seq.camera = opt.camera;
  auto scene = render::GenerateScene(opt.scene, seed);
  EXPECT_TRUE(scene.ok()) << scene.status().ToString();
  if (!scene.ok()) return seq;
  auto poses = render::GenerateTrajectory(*scene, opt.trajectory, seed);
  EXPECT_TRUE(poses.ok()) << poses.status().ToString();
  if (!poses.ok()) return seq;
  render::RenderOptions ro;
  ro.compute_gray = true;
  render::Renderer renderer(*scene, opt.camera, ro);
  const auto gains = render::GenerateExposureGains(opt.photometric, num_frames, opt.trajectory.fps, seed);
  for (int i = 0; i < num_frames; ++i) {
    const render::PhotometricParams pp = render::FrameParams(opt.photometric, gains[i], seed, i);
    render::RenderedFrame f = renderer.Render((*poses)[i], pp);
    seq.frames.push_back({std::move(f.gray), std::move(f.depth), (*poses)[i], i / opt.trajectory.fps});
  }
  return seq;
}

TestSequence RenderAtPoses(uint64_t seed, const std::vector<SE3>& poses, double fps) {
  render::SequenceOptions opt;
  TestSequence seq;
  seq.camera = opt.camera;
  auto scene = render::GenerateScene(opt.scene, seed);
  EXPECT_TRUE(scene.ok()) << scene.status().ToString();
  if (!scene.ok()) return seq;
  render::RenderOptions ro;
  ro.compute_gray = true;
  render::Renderer renderer(*scene, opt.camera, ro);
  for (size_t i = 0; i < poses.size(); ++i) {
    render::RenderedFrame f = renderer.Render(poses[i], render::PhotometricParams{});
    seq.frames.push_back({std::move(f.gray), std::move(f.depth), poses[i], double(i) / fps});
  }
  return seq;
}

double TranslationError(const SE3& a, const SE3& b) { return (a.translation() - b.translation()).norm(); }
double RotationErrorDeg(const SE3& a, const SE3& b) { return RotationAngle(a.inverse() * b) * 180.0 / M_PI; }

}  // namespace tandem::vo::testing
