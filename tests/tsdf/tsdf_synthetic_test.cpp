// Fusing the renderer's ground-truth depth must rebuild its ground-truth
// mesh: accuracy and completion (over the surfaces the sequence observed) at
// or below one voxel, completion ratio of at least 95 %. And ray-casting the
// map at a fused frame's pose must reproduce that frame's depth.
#include <algorithm>
#include <iostream>

#include <gtest/gtest.h>

#include "tandem/eval/mesh_metrics.h"
#include "tandem/render/renderer.h"
#include "tandem/render/scene.h"
#include "tandem/render/trajectory.h"
#include "tandem/tsdf/tsdf_map.h"

namespace tandem::tsdf {
namespace {

struct Fused {
  render::Scene scene;
  std::vector<eval::DepthView> views;
  std::unique_ptr<TsdfMap> map;
};

// 90 frames (3 s) of the default trajectory, 320x240 to keep the test quick.
Fused FuseSequence(uint64_t seed) {
  auto scene = render::GenerateScene({}, seed);
  EXPECT_TRUE(scene.ok()) << scene.status().ToString();
  Fused f{std::move(*scene), {}, nullptr};
  render::TrajectoryOptions topt;
  topt.num_frames = 90;
  auto poses = render::GenerateTrajectory(f.scene, topt, seed);
  EXPECT_TRUE(poses.ok()) << poses.status().ToString();
  const PinholeCamera K = render::DefaultCamera().Resized(320, 240);
  render::Renderer renderer(f.scene, K);
  auto map = TsdfMap::Create({});
  EXPECT_TRUE(map.ok());
  f.map = std::move(*map);
  for (const SE3& T : *poses) {
    render::RenderedFrame frame = renderer.Render(T);
    EXPECT_TRUE(f.map->Integrate(frame.depth, &frame.rgb, K, T).ok());
    f.views.push_back({K, T, std::move(frame.depth)});
  }
  f.map->UpdateMesh();
  return f;
}

TEST(TsdfSyntheticTest, FusedGroundTruthDepthRebuildsTheMesh) {
  for (uint64_t seed : {1u, 2u}) {
    Fused f = FuseSequence(seed);
    const TriangleMesh mesh = f.map->ExtractMesh();
    ASSERT_GT(mesh.triangles.size(), 10000u);
    auto m = eval::EvaluateMesh(f.scene.mesh(), mesh, {}, &f.views);
    ASSERT_TRUE(m.ok()) << m.status().ToString();
    std::cout << "seed " << seed << ": accuracy " << m->accuracy_m * 100 << " cm, completion "
              << m->completion_m * 100 << " cm, completion ratio " << m->completion_ratio * 100 << " %, "
              << f.map->num_blocks() << " blocks\n";
    const double voxel = f.map->options().voxel_size_m;
    EXPECT_LE(m->accuracy_m, voxel);
    EXPECT_LE(m->completion_m, voxel);
    EXPECT_GE(m->completion_ratio, 0.95);
  }
}

TEST(TsdfSyntheticTest, RaycastAtAFusedPoseReproducesItsDepth) {
  Fused f = FuseSequence(3);
  for (size_t i : {size_t(10), size_t(45), size_t(80)}) {
    const eval::DepthView& v = f.views[i];
    auto r = f.map->Raycast(v.camera, v.T_world_cam);
    ASSERT_TRUE(r.ok());
    std::vector<float> err;
    size_t valid = 0;
    for (size_t p = 0; p < v.depth.size(); ++p) {
      if (!IsValidDepth(v.depth.data()[p])) continue;
      ++valid;
      if (IsValidDepth(r->depth.data()[p])) err.push_back(std::abs(r->depth.data()[p] - v.depth.data()[p]));
    }
    ASSERT_GT(err.size(), valid * 9 / 10) << "frame " << i << ": ray-cast missed too many pixels";
    std::nth_element(err.begin(), err.begin() + err.size() / 2, err.end());
    std::cout << "frame " << i << ": median |ray-cast - depth| " << err[err.size() / 2] * 1000 << " mm, hit "
              << 100.0 * err.size() / valid << " %\n";
    EXPECT_LT(err[err.size() / 2], 0.5 * f.map->options().voxel_size_m);
  }
}

}  // namespace
}  // namespace tandem::tsdf
