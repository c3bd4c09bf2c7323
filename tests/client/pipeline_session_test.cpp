// The one-process pipeline of tandem_run (client/apps: RunPipelineSession
// and the per-map evaluation, pipeline_eval.h) with the real VO on rendered
// frames and the real server (sensor depth, in-process channel). The input
// jumps to another room after 30 frames: the VO loses tracking and starts
// a second map, which goes to a second session; the run is split into its
// two maps and each is evaluated against its own ground truth.
#include <cstdio>
#include <filesystem>
#include <memory>
#include <set>

#include <gtest/gtest.h>

#include "pipeline_eval.h"
#include "pipeline_session.h"
#include "tandem/common/io.h"
#include "tandem/service/mapping_server.h"
#include "test_utils.h"
#include "vo_test_scene.h"

namespace tandem::apps {
namespace {

// Rendered frames as a Dataset: room 1 (seed 1), then room 2 (seed 2), with
// each room's ground truth in its own world frame.
class TwoRooms final : public Dataset {
 public:
  TwoRooms(int first, int second) {
    const double dt = 1.0 / 30.0;
    for (uint64_t seed : {1, 2}) {
      const vo::testing::TestSequence seq = vo::testing::RenderTestSequence(seed, seed == 1 ? first : second);
      camera_ = seq.camera;
      for (const vo::testing::TestFrame& f : seq.frames) {
        Frame frame;
        frame.index = frames_.size();
        frame.timestamp = double(frame.index) * dt;
        frame.gray = f.gray;
        frame.rgb = ImageRgb(f.gray.width(), f.gray.height());
        for (size_t p = 0; p < f.gray.size(); ++p) {
          const auto v = uint8_t(std::clamp(std::lround(f.gray.data()[p]), 0L, 255L));
          frame.rgb.data()[p] = {v, v, v};
        }
        frame.depth = f.depth;
        frame.has_pose = true;
        frame.T_world_cam = f.T_world_cam;
        gt_.push_back({frame.timestamp, f.T_world_cam});
        frames_.push_back(std::move(frame));
      }
    }
  }
  std::string kind() const override { return "synthetic"; }
  const std::string& root() const override { return root_; }
  const PinholeCamera& camera() const override { return camera_; }
  size_t size() const override { return frames_.size(); }
  double timestamp(size_t i) const override { return frames_.at(i).timestamp; }
  StatusOr<Frame> Load(size_t i) const override {
    if (i >= frames_.size()) return NotFound("no frame " + std::to_string(i));
    return frames_[i];
  }
  const Trajectory& ground_truth() const override { return gt_; }

 private:
  std::string root_;
  PinholeCamera camera_;
  std::vector<Frame> frames_;
  Trajectory gt_;
};

TEST(PipelineSessionTest, AVoResetGivesTwoSessionsAndEachIsEvaluatedInItsOwnFrame) {
  // tests/client/vo_events_test.cpp measured this input: tracking is lost
  // at frame 30 and the VO initialises again in room 2.
  constexpr int kFirst = 30, kSecond = 40;
  const TwoRooms dataset(kFirst, kSecond);
  const std::string store = tandem::testing::MakeTempDir("pipeline_session_test");
  service::ServerOptions so;
  so.store_dir = store;
  so.log_events = false;  // depth_source sensor (the default): the frames' depth
  FusedDepthLog fused;
  so.map.depth_observer = fused.Observer();
  auto server = std::make_unique<service::MappingServer>(so);
  ASSERT_TRUE(server->Start("").ok());

  PipelineSessionOptions po;
  po.channel = server->InProcessChannel();
  po.client_name = "pipeline_test";
  po.vo.vo.verbose = false;
  po.keep_rendered_depth = true;
  po.send_sensor_depth = true;
  // The VO waits for each window's answer, so when the server's depth
  // reaches the tracker does not depend on this machine's timing.
  po.wait_for_map = true;
  auto run = RunPipelineSession(dataset, po);
  ASSERT_TRUE(run.ok()) << run.status().ToString();
  std::printf("resets %zu, %zu frames tracked, %zu maps\n", run->vo.resets, run->trajectory.size(), run->maps.size());
  ASSERT_EQ(run->vo.resets, 1u);
  ASSERT_EQ(run->maps.size(), 2u);

  // One session per map, in order; the first is the result's own.
  const PipelineMap& a = run->maps[0];
  const PipelineMap& b = run->maps[1];
  EXPECT_EQ(a.credentials.session_id, run->session_id);
  EXPECT_FALSE(b.credentials.session_id.empty());
  EXPECT_NE(a.credentials.session_id, b.credentials.session_id);
  EXPECT_EQ(a.map_index, 0);
  EXPECT_EQ(b.map_index, 1);
  EXPECT_GT(b.first_keyframe_id, a.first_keyframe_id);
  for (const auto& [id, frame] : run->keyframe_frame) {
    EXPECT_EQ(id >= b.first_keyframe_id, frame >= size_t(kFirst)) << "keyframe " << id << " at frame " << frame;
  }
  // The trajectory split at the reset: room 1's frames in map 1, room 2's in map 2.
  ASSERT_FALSE(a.trajectory.empty());
  ASSERT_FALSE(b.trajectory.empty());
  EXPECT_EQ(a.trajectory.size() + b.trajectory.size(), run->trajectory.size());
  const double reset_t = dataset.timestamp(kFirst);
  EXPECT_LT(a.trajectory.back().timestamp, reset_t);
  EXPECT_GE(b.trajectory.front().timestamp, reset_t);

  // Each map against its room's ground truth, aligned on its own.
  std::vector<MapEvaluation> evals;
  for (size_t k = 0; k < 2; ++k) {
    evals.push_back(EvaluateMap(dataset, *run, k, fused.Of(run->maps[k].credentials.session_id), {}, nullptr));
    PrintMapEvaluation(evals.back(), 2);
  }
  for (const MapEvaluation& e : evals) {
    SCOPED_TRACE("map " + std::to_string(e.number));
    EXPECT_EQ(e.session_id, run->maps[e.number - 1].credentials.session_id);
    ASSERT_TRUE(e.trajectory.has_value()) << e.trajectory_error;
    EXPECT_EQ(e.trajectory->ate.translation_m.count, e.frames);
    EXPECT_GE(e.keyframes, 1u);
    EXPECT_GT(e.mvs_depth.num_images(), 0u);
    EXPECT_GT(e.raycast_depth.num_images(), 0u);
    EXPECT_FALSE(e.mesh.has_value());
    EXPECT_EQ(e.mesh_note, "no ground-truth mesh");
  }
  const double ate_a = evals[0].trajectory->ate.translation_m.rmse, ate_b = evals[1].trajectory->ate.translation_m.rmse;
  // Measured 2.55 mm and 1.67 mm (vo_events_test: 2.55 and 1.76 for the
  // VO alone); bounds about 2.3x, as there.
  EXPECT_LT(ate_a, 0.006);
  EXPECT_LT(ate_b, 0.004);
  // The fused depth (the frames' depth in VO scale, by the link's median
  // ratio to the sparse depths), scaled by each map's own alignment, is the
  // renderer's depth: measured abs-rel 0.012 and 0.028, a1 100 % in both.
  for (const MapEvaluation& e : evals) {
    EXPECT_LT(e.mvs_depth.MeanOverImages().abs_rel, 0.06) << "map " << e.number;
    EXPECT_GE(e.mvs_depth.MeanOverImages().a1, 0.99) << "map " << e.number;
  }
  // One alignment over both maps (what evaluating the run as one session did)
  // cannot fit two unrelated frames.
  auto mixed = eval::EvaluateTrajectory(dataset.ground_truth(), run->trajectory);
  ASSERT_TRUE(mixed.ok()) << mixed.status().ToString();
  std::printf("ATE map 1 %.2f mm, map 2 %.2f mm; both under one alignment %.1f mm\n", 1e3 * ate_a, 1e3 * ate_b,
              1e3 * mixed->ate.translation_m.rmse);
  EXPECT_GT(mixed->ate.translation_m.rmse, 10 * std::max(ate_a, ate_b));
  const CombinedAte all = CombineAte(evals);
  EXPECT_EQ(all.maps, 2u);
  EXPECT_EQ(all.frames, run->trajectory.size());
  EXPECT_LE(all.rmse_m, std::max(ate_a, ate_b));
  EXPECT_GE(all.rmse_m, std::min(ate_a, ate_b));

  server->Shutdown();
  server.reset();
  (void)tandem::RemoveTree(store);
}

}  // namespace
}  // namespace tandem::apps
