// The VO's reactions to events in its input, end to end on short rendered
// sequences: DSO's keyframe criteria (a brightness jump, translation flow,
// rotation flow) and the reset on tracking loss (the input jumps to another
// room). Bounds from measurement, see the commit.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <set>
#include <string>

#include "tandem/eval/trajectory_metrics.h"
#include "tandem/render/renderer.h"
#include "tandem/render/scene.h"
#include "tandem/render/sequence.h"
#include "tandem/vo/visual_odometry.h"
#include "vo_test_scene.h"

namespace tandem::vo {
namespace {

// Reset test: measured Sim(3) ATE 2.55 mm (first room, 30 poses) and 1.76 mm
// (second room, 40 poses); bound about 2.3x.
constexpr double kRoomAteBound = 0.006;

struct Input {
  ImageF gray;
  double timestamp;
};

struct VoRun {
  std::vector<KeyframeMessage> messages;
  Trajectory frames;
  VoStats stats;
  bool initialized = false;
  std::string log;
};

VoRun RunInputs(const PinholeCamera& camera, const std::vector<Input>& inputs, VoOptions opt) {
  opt.verbose = true;
  VoRun out;
  auto vo = VisualOdometry::Create(camera, opt);
  EXPECT_TRUE(vo.ok()) << vo.status().ToString();
  if (!vo.ok()) return out;
  (*vo)->SetKeyframeCallback([&out](const KeyframeMessage& m) { out.messages.push_back(m); });
  ::testing::internal::CaptureStderr();
  for (size_t i = 0; i < inputs.size(); ++i) (*vo)->AddFrame(inputs[i].gray, inputs[i].timestamp, 0.0, i);
  (*vo)->Finish();
  out.log = ::testing::internal::GetCapturedStderr();
  out.frames = (*vo)->FrameTrajectory();
  out.stats = (*vo)->stats();
  out.initialized = (*vo)->initialized();
  return out;
}

std::set<size_t> KeyframeFrames(const VoRun& r) {
  std::set<size_t> s;
  for (const KeyframeMessage& m : r.messages) s.insert(m.frame_index);
  return s;
}

// RMS optical flow (px) of a motion T_new_old of the camera over the pixels
// of `depth` (the same formula as the tracker's, over every pixel).
double RmsFlow(const PinholeCamera& c, const DepthMap& depth, const SE3& T_new_old, bool translation_only) {
  double s = 0;
  int n = 0;
  for (int y = 0; y < depth.height(); y += 4)
    for (int x = 0; x < depth.width(); x += 4) {
      const float z = depth(x, y);
      if (!(z > 0)) continue;
      const Vec3 p((x - c.cx) / c.fx * z, (y - c.cy) / c.fy * z, z);
      const Vec3 q = translation_only ? Vec3(p + T_new_old.translation()) : Vec3(T_new_old * p);
      if (q.z() <= 0) continue;
      const Eigen::Vector2d uv = c.Project(q);
      s += (uv - Eigen::Vector2d(x, y)).squaredNorm();
      ++n;
    }
  return n ? std::sqrt(s / n) : 0.0;
}

// Keyframe decision (DSO; visual_odometry.cpp): score = translation flow /
// 25 px + flow / 50 px + |log brightness| / 0.5, a keyframe at >= 1. The
// residual criterion (kf_rmse_factor) is switched off, so that only the
// score decides. After 30 frames of seed 1 (initialisation and its own
// keyframes) the camera stops; then, each followed by static frames:
//   a brightness jump x0.5 (|log| 0.69: score 1.39) -> keyframe;
//   a sideways translation of 25 px translation flow (18.6 cm; score 1.5)
//     -> keyframe;
//   a yaw rotation of 4.1 deg (36.6 px flow over all pixels, no translation
//     flow; score 0.73) -> no keyframe: the same flow as translation would
//     score 2.2;
//   a second yaw, 8.9 deg from that keyframe (80 px, score 1.6) -> keyframe.
// Static frames make none. Measured: keyframes at frames 14 22 (moving
// part), 36, 43, 57 (the events), none at 50 (the small rotation).
TEST(voVisualOdometryEvents, KeyframeOnBrightnessTranslationFlowAndRotationFlow) {
  constexpr int kMoving = 30, kStatic = 6;
  auto seq = testing::RenderTestSequence(1, kMoving);
  ASSERT_EQ(int(seq.frames.size()), kMoving);
  const PinholeCamera& cam = seq.camera;
  render::SequenceOptions so;
  auto scene = render::GenerateScene(so.scene, 1);
  ASSERT_TRUE(scene.ok());
  render::RenderOptions ro;
  ro.compute_gray = true;
  render::Renderer renderer(*scene, cam, ro);

  std::vector<Input> in;
  for (const auto& f : seq.frames) in.push_back({f.gray, f.timestamp});
  const double dt = seq.frames[1].timestamp - seq.frames[0].timestamp;
  auto push = [&](const ImageF& img, int times) {
    for (int i = 0; i < times; ++i) in.push_back({img, in.back().timestamp + dt});
  };
  auto darker = [](ImageF img) {
    for (float& v : img.pixels()) v *= 0.5f;
    return img;
  };
  const SE3 T0 = seq.frames.back().T_world_cam;
  const DepthMap& depth0 = seq.frames.back().depth;
  push(seq.frames.back().gray, kStatic);
  const size_t brightness_frame = in.size();
  push(darker(seq.frames.back().gray), kStatic + 1);

  // Sideways translation (camera x) with 25 px translation flow.
  const double mean_flow_per_m = RmsFlow(cam, depth0, SE3(Eigen::Quaterniond::Identity(), Vec3(1e-3, 0, 0)), true) / 1e-3;
  const double tx = 25.0 / mean_flow_per_m;
  const SE3 T1 = T0 * SE3(Eigen::Quaterniond::Identity(), Vec3(tx, 0, 0));  // T_world_cam
  const render::RenderedFrame f1 = renderer.Render(T1);
  const double flow_t = RmsFlow(cam, depth0, T1.inverse() * T0, false);
  const size_t translation_frame = in.size();
  push(darker(f1.gray), kStatic + 1);

  // Yaw (camera y) with ~30 px flow, then ~65 px from T1 in all.
  auto yaw = [](double deg) { return SE3(Eigen::Quaterniond(Eigen::AngleAxisd(deg * M_PI / 180.0, Vec3::UnitY())), Vec3::Zero()); };
  const double deg1 = 30.0 / cam.fx * 180.0 / M_PI, deg2 = 65.0 / cam.fx * 180.0 / M_PI;
  const SE3 T2 = T1 * yaw(deg1), T3 = T1 * yaw(deg2);
  const render::RenderedFrame f2 = renderer.Render(T2), f3 = renderer.Render(T3);
  const double flow_r1 = RmsFlow(cam, f1.depth, T2.inverse() * T1, false);
  const double flow_r1_t = RmsFlow(cam, f1.depth, T2.inverse() * T1, true);
  const double flow_r2 = RmsFlow(cam, f1.depth, T3.inverse() * T1, false);
  const size_t rotation_small_frame = in.size();
  push(darker(f2.gray), kStatic + 1);
  const size_t rotation_large_frame = in.size();
  push(darker(f3.gray), kStatic + 1);
  std::printf("events: translation %.1f cm (flow %.1f px), yaw %.2f deg (flow %.1f px, translation flow %.2f), "
              "yaw %.2f deg (flow %.1f px)\n",
              100 * tx, flow_t, deg1, flow_r1, flow_r1_t, deg2, flow_r2);

  VoOptions opt;
  opt.kf_rmse_factor = 1e9;
  const VoRun r = RunInputs(cam, in, opt);
  const std::set<size_t> kfs = KeyframeFrames(r);
  std::string list;
  for (size_t k : kfs) list += std::to_string(k) + " ";
  std::printf("keyframes at frames: %s(resets %zu)\n", list.c_str(), r.stats.resets);
  EXPECT_EQ(r.stats.resets, 0u);
  EXPECT_EQ(r.frames.size(), in.size());
  EXPECT_TRUE(kfs.count(brightness_frame)) << "brightness jump at frame " << brightness_frame;
  EXPECT_TRUE(kfs.count(translation_frame)) << "translation at frame " << translation_frame;
  EXPECT_FALSE(kfs.count(rotation_small_frame)) << "small rotation at frame " << rotation_small_frame;
  EXPECT_TRUE(kfs.count(rotation_large_frame)) << "large rotation at frame " << rotation_large_frame;
  // Nothing else after the camera stopped (the static frames): only the
  // three events, allowing for a keyframe of the moving part that is made
  // on the first static frame.
  for (size_t k : kfs) {
    if (k > size_t(kMoving)) {
      EXPECT_TRUE(k == brightness_frame || k == translation_frame || k == rotation_large_frame)
          << "keyframe at static frame " << k;
    }
  }
}

// Reset on tracking loss: 30 frames of seed 1's room, then the input jumps
// to seed 2's room (another scene and trajectory). The VO must say so (the
// TRACKING LOST line, stats.resets), not go on with garbage poses, and
// initialise again in the new room and track it.
// Initialisation: a camera that does not move cannot initialise. The VO
// says why in its log ("motion too small"), counts the failure, retries from
// a later frame, and initialises once the camera moves; the frames after
// that get poses.
TEST(voVisualOdometryEvents, InitialisationFailsWithAReasonAndRetriesUntilTheCameraMoves) {
  constexpr int kStill = 60, kMoving = 30;
  const auto a = testing::RenderTestSequence(1, kMoving);
  ASSERT_EQ(int(a.frames.size()), kMoving);
  const double dt = a.frames[1].timestamp - a.frames[0].timestamp;
  std::vector<Input> in;
  for (int i = 0; i < kStill; ++i) in.push_back({a.frames[0].gray, i * dt});
  for (const auto& f : a.frames) in.push_back({f.gray, kStill * dt + f.timestamp});
  const VoRun r = RunInputs(a.camera, in, VoOptions{});
  const size_t failed = r.log.find("initialisation failed from frame ");
  ASSERT_NE(failed, std::string::npos) << r.log;
  std::printf("log: %s\n", r.log.substr(failed, r.log.find('\n', failed) - failed).c_str());
  EXPECT_NE(r.log.find("motion too small", failed), std::string::npos) << r.log;
  EXPECT_NE(r.log.find("retrying from frame", failed), std::string::npos);
  EXPECT_GE(r.stats.init_failures, 1u);
  // Initialised from a frame of the moving part, and that part has poses.
  const size_t ok = r.log.find("initialised from frames ");
  ASSERT_NE(ok, std::string::npos) << r.log;
  const size_t second = std::stoul(r.log.substr(r.log.find(" and ", ok) + 5));
  std::printf("log: %s\n", r.log.substr(ok, r.log.find('\n', ok) - ok).c_str());
  EXPECT_GE(second, size_t(kStill));
  EXPECT_TRUE(r.initialized);
  size_t moving_poses = 0;
  for (const StampedPose& p : r.frames) moving_poses += p.timestamp >= kStill * dt - 1e-9;
  std::printf("init failures %zu, poses in the moving part %zu of %d\n", r.stats.init_failures, moving_poses,
              kMoving);
  EXPECT_GE(moving_poses, size_t(kMoving) / 2);
}

// A camera that only turns (no baseline) cannot initialise either: the VO
// names the rotation as the reason, retries, and initialises once the
// camera also translates.
TEST(voVisualOdometryEvents, InitialisationRefusesAPureRotationAndRetries) {
  const auto start = testing::RenderTestSequence(1, 1);
  ASSERT_EQ(start.frames.size(), 1u);
  const SE3 T0 = start.frames[0].T_world_cam;
  constexpr int kTurn = 60, kMove = 40;
  std::vector<SE3> poses;
  for (int i = 0; i < kTurn; ++i) {  // yaw about the camera centre, 0.25 deg per frame
    poses.push_back(T0 * SE3(Eigen::Quaterniond(Eigen::AngleAxisd(0.25 * M_PI / 180.0 * i, Vec3::UnitY())), Vec3::Zero()));
  }
  const SE3 T1 = poses.back();
  for (int i = 1; i <= kMove; ++i) poses.push_back(T1 * SE3(Eigen::Quaterniond::Identity(), Vec3(0.006 * i, 0, 0)));
  const auto seq = testing::RenderAtPoses(1, poses);
  ASSERT_EQ(seq.frames.size(), poses.size());
  std::vector<Input> in;
  for (const auto& f : seq.frames) in.push_back({f.gray, f.timestamp});
  const VoRun r = RunInputs(seq.camera, in, VoOptions{});
  const size_t failed = r.log.find("initialisation failed from frame ");
  ASSERT_NE(failed, std::string::npos) << r.log;
  std::printf("log: %s\n", r.log.substr(failed, r.log.find('\n', failed) - failed).c_str());
  EXPECT_NE(r.log.substr(failed, r.log.find('\n', failed) - failed).find("rotational"), std::string::npos) << r.log;
  EXPECT_GE(r.stats.init_failures, 1u);
  const size_t ok = r.log.find("initialised from frames ");
  ASSERT_NE(ok, std::string::npos) << r.log;
  std::printf("log: %s\n", r.log.substr(ok, r.log.find('\n', ok) - ok).c_str());
  const size_t second = std::stoul(r.log.substr(r.log.find(" and ", ok) + 5));
  EXPECT_GE(second, size_t(kTurn));
  EXPECT_TRUE(r.initialized);
}

TEST(voVisualOdometryEvents, ResetsWithLogLineWhenTheInputJumpsToAnotherRoomAndRecovers) {
  constexpr int kFirst = 30, kSecond = 40;
  const auto a = testing::RenderTestSequence(1, kFirst);
  const auto b = testing::RenderTestSequence(2, kSecond);
  ASSERT_EQ(int(a.frames.size()), kFirst);
  ASSERT_EQ(int(b.frames.size()), kSecond);
  const double dt = a.frames[1].timestamp - a.frames[0].timestamp;
  std::vector<Input> in;
  Trajectory gt_a, gt_b;
  for (const auto& f : a.frames) {
    in.push_back({f.gray, f.timestamp});
    gt_a.push_back({f.timestamp, f.T_world_cam});
  }
  for (const auto& f : b.frames) {
    const double t = kFirst * dt + f.timestamp;
    in.push_back({f.gray, t});
    gt_b.push_back({t, f.T_world_cam});
  }
  const VoRun r = RunInputs(a.camera, in, VoOptions{});
  std::printf("resets %zu, init failures %zu, frames with a pose %zu of %zu, keyframes %zu\n", r.stats.resets,
              r.stats.init_failures, r.frames.size(), in.size(), r.messages.size());
  EXPECT_EQ(r.stats.resets, 1u);
  const size_t pos = r.log.find("TRACKING LOST at frame ");
  ASSERT_NE(pos, std::string::npos) << r.log;
  const size_t lost_frame = std::stoul(r.log.substr(pos + 23));
  std::printf("log: %s\n", r.log.substr(pos, r.log.find('\n', pos) - pos).c_str());
  EXPECT_GE(lost_frame, size_t(kFirst));
  EXPECT_LE(lost_frame, size_t(kFirst) + 1) << "the jump should be noticed at once";
  EXPECT_NE(r.log.find("resetting and re-initialising"), std::string::npos);
  // Re-initialised: initialised at the end, keyframes from the new room.
  EXPECT_TRUE(r.initialized);
  size_t new_room_kfs = 0;
  for (const KeyframeMessage& m : r.messages) new_room_kfs += m.frame_index >= size_t(kFirst);
  EXPECT_GE(new_room_kfs, 2u);
  // No garbage: the poses of each part fit its own room (Sim(3) ATE), and
  // the second room's frames have poses again.
  Trajectory est_a, est_b;
  for (const StampedPose& p : r.frames) (p.timestamp < kFirst * dt - 1e-9 ? est_a : est_b).push_back(p);
  ASSERT_GE(est_a.size(), 10u);
  ASSERT_GE(est_b.size(), 10u);
  auto ea = eval::EvaluateTrajectory(gt_a, est_a);
  auto eb = eval::EvaluateTrajectory(gt_b, est_b);
  ASSERT_TRUE(ea.ok()) << ea.status().ToString();
  ASSERT_TRUE(eb.ok()) << eb.status().ToString();
  std::printf("ATE first room %.2f mm over %zu poses, second room %.2f mm over %zu poses\n",
              1e3 * ea->ate.translation_m.rmse, est_a.size(), 1e3 * eb->ate.translation_m.rmse, est_b.size());
  EXPECT_LT(ea->ate.translation_m.rmse, kRoomAteBound);
  EXPECT_LT(eb->ate.translation_m.rmse, kRoomAteBound);
  EXPECT_GE(est_b.size(), size_t(kSecond) - 10);  // measured: all 40
}

}  // namespace
}  // namespace tandem::vo
