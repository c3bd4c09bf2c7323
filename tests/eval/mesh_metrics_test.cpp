#include "tandem/eval/mesh_metrics.h"

#include <chrono>
#include <cmath>
#include <iostream>

#include <gtest/gtest.h>

namespace tandem::eval {
namespace {

// An axis-aligned rectangle [x0, x1] x [y0, y1] at height z, as n x n quads.
TriangleMesh Plane(float x0, float x1, float y0, float y1, float z, int n) {
  TriangleMesh m;
  for (int j = 0; j <= n; ++j) {
    for (int i = 0; i <= n; ++i) {
      m.vertices.emplace_back(x0 + (x1 - x0) * float(i) / float(n), y0 + (y1 - y0) * float(j) / float(n), z);
    }
  }
  for (int j = 0; j < n; ++j) {
    for (int i = 0; i < n; ++i) {
      const int a = j * (n + 1) + i, b = a + 1, c = a + n + 1, d = c + 1;
      m.triangles.emplace_back(a, b, d);
      m.triangles.emplace_back(a, d, c);
    }
  }
  return m;
}

TEST(SampleMeshSurface, CountDeterminismAndAreaUniformity) {
  // Two triangles of area 0.5 and 1.5.
  TriangleMesh m;
  m.vertices = {{0, 0, 0}, {1, 0, 0}, {0, 1, 0}, {10, 0, 0}, {13, 0, 0}, {10, 1, 0}};
  m.triangles = {{0, 1, 2}, {3, 4, 5}};
  MeshSamplingOptions opt;
  opt.samples_per_m2 = 1000;
  auto s = SampleMeshSurface(m, opt);
  ASSERT_TRUE(s.ok()) << s.status().ToString();
  EXPECT_EQ(s->size(), 2000u);
  size_t in_first = 0;
  for (const Eigen::Vector3f& p : *s) {
    if (p.x() < 5) {
      ++in_first;
      EXPECT_GE(p.x(), 0.0f);
      EXPECT_GE(p.y(), 0.0f);
      EXPECT_LE(p.x() + p.y(), 1.0f + 1e-6f);
    } else {
      EXPECT_GE(p.x(), 10.0f);
      EXPECT_LE((p.x() - 10.0f) / 3.0f + p.y(), 1.0f + 1e-6f);
    }
  }
  EXPECT_EQ(in_first, 500u);
  auto again = SampleMeshSurface(m, opt);
  ASSERT_TRUE(again.ok());
  EXPECT_EQ(*again, *s);

  MeshSamplingOptions count;
  count.target_count = 777;
  auto c = SampleMeshSurface(m, count);
  ASSERT_TRUE(c.ok());
  EXPECT_NEAR(double(c->size()), 777.0, 1.0);
}

TEST(SampleMeshSurface, SpreadsEvenlyOverAPlane) {
  // Quadrant counts of a unit square are within 2 % of a quarter each.
  auto s = SampleMeshSurface(Plane(0, 1, 0, 1, 0, 7), MeshSamplingOptions{});
  ASSERT_TRUE(s.ok());
  EXPECT_EQ(s->size(), 20000u);
  size_t q[4] = {0, 0, 0, 0};
  for (const Eigen::Vector3f& p : *s) ++q[(p.x() > 0.5f ? 1 : 0) + (p.y() > 0.5f ? 2 : 0)];
  for (size_t n : q) EXPECT_NEAR(double(n) / 20000.0, 0.25, 0.005);
}

TEST(SampleMeshSurface, RejectsBadInput) {
  EXPECT_FALSE(SampleMeshSurface(TriangleMesh{}, {}).ok());
  TriangleMesh bad = Plane(0, 1, 0, 1, 0, 1);
  bad.triangles.push_back({0, 1, 99});
  EXPECT_FALSE(SampleMeshSurface(bad, {}).ok());
  MeshSamplingOptions zero;
  zero.samples_per_m2 = 0;
  EXPECT_FALSE(SampleMeshSurface(Plane(0, 1, 0, 1, 0, 1), zero).ok());
}

TEST(EvaluateMesh, IdenticalMeshesScoreZeroAndFullCompletion) {
  const TriangleMesh m = Plane(0, 1, 0, 1, 0, 4);
  auto r = EvaluateMesh(m, m);
  ASSERT_TRUE(r.ok()) << r.status().ToString();
  EXPECT_NEAR(r->accuracy_m, 0.0, 1e-7);
  EXPECT_NEAR(r->completion_m, 0.0, 1e-7);
  EXPECT_EQ(r->completion_ratio, 1.0);
  EXPECT_EQ(r->precision_ratio, 1.0);
}

TEST(EvaluateMesh, PlaneShiftedByOneCentimetre) {
  // Dense samples (1 per mm^2) so in-plane spacing adds little to the 1 cm gap.
  MeshEvalOptions opt;
  opt.sampling.samples_per_m2 = 1e6;
  auto r = EvaluateMesh(Plane(0, 0.3f, 0, 0.3f, 0, 3), Plane(0, 0.3f, 0, 0.3f, 0.01f, 5), opt);
  ASSERT_TRUE(r.ok()) << r.status().ToString();
  EXPECT_NEAR(r->accuracy_m, 0.01, 2e-4);
  EXPECT_NEAR(r->completion_m, 0.01, 2e-4);
  EXPECT_EQ(r->completion_ratio, 1.0);
  opt.threshold_m = 0.005;
  auto tight = EvaluateMesh(Plane(0, 0.3f, 0, 0.3f, 0, 3), Plane(0, 0.3f, 0, 0.3f, 0.01f, 5), opt);
  ASSERT_TRUE(tight.ok());
  EXPECT_EQ(tight->completion_ratio, 0.0);
}

TEST(EvaluateMesh, MissingHalfHalvesCompletionRatio) {
  // GT 2 m x 1 m; the prediction covers x < 1 only. GT samples within the
  // 5 cm threshold of the cut also count: expected ratio (1 + 0.05) / 2.
  auto r = EvaluateMesh(Plane(0, 2, 0, 1, 0, 8), Plane(0, 1, 0, 1, 0, 4));
  ASSERT_TRUE(r.ok()) << r.status().ToString();
  EXPECT_NEAR(r->completion_ratio, 0.525, 0.01);
  // Two independent samplings of one plane: point-to-point distances have a
  // floor of about 0.5 / sqrt(density) = 3.5 mm at the default density.
  EXPECT_NEAR(r->accuracy_m, 0.0, 0.005);
  EXPECT_GT(r->completion_m, 0.2);  // the missing half is on average 0.5 m away
  EXPECT_EQ(r->precision_ratio, 1.0);
}

// A camera 1 m above the unit floor square looking straight down sees
// exactly the square (100 x 100 pixels, depth 1 m everywhere).
DepthView TopDownView() {
  DepthView v;
  v.camera.fx = 100;
  v.camera.fy = 100;
  v.camera.cx = 49.5;
  v.camera.cy = 49.5;
  v.camera.width = 100;
  v.camera.height = 100;
  Mat3 R_world_cam;
  R_world_cam << 1, 0, 0, 0, -1, 0, 0, 0, -1;  // camera z points down
  v.T_world_cam = SE3(R_world_cam, Vec3(0.5, 0.5, 1.0));
  v.depth = DepthMap(100, 100, 1.0f);
  return v;
}

TEST(ObservedMask, KeepsOnlyPointsSeenAtTheirDepth) {
  const std::vector<DepthView> views = {TopDownView()};
  const std::vector<Eigen::Vector3f> points = {
      {0.5f, 0.5f, 0.0f},    // on the floor, seen
      {0.2f, 0.9f, 0.01f},   // 1 cm off the floor: within the 2 cm tolerance
      {0.5f, 0.5f, -0.5f},   // under the floor: occluded
      {5.0f, 5.0f, 0.0f},    // outside the image
      {0.5f, 0.5f, 2.0f},    // behind the camera
  };
  EXPECT_EQ(ObservedMask(points, views), (std::vector<uint8_t>{1, 1, 0, 0, 0}));
  DepthView no_depth = TopDownView();
  no_depth.depth.fill(0.0f);
  EXPECT_EQ(ObservedMask(points, {no_depth}), (std::vector<uint8_t>(5, 0)));
}

TEST(EvaluateMesh, ObservedOnlyCompletionDropsUnseenFaces) {
  // GT: the floor (seen), a plane under it (occluded) and one far away (outside
  // the view). The prediction is the floor only.
  TriangleMesh gt = Plane(0, 1, 0, 1, 0, 4);
  gt.Append(Plane(0, 1, 0, 1, -0.5f, 4));
  gt.Append(Plane(5, 6, 0, 1, 0, 4));
  const TriangleMesh pred = Plane(0, 1, 0, 1, 0, 3);
  auto all = EvaluateMesh(gt, pred);
  ASSERT_TRUE(all.ok()) << all.status().ToString();
  EXPECT_NEAR(all->completion_ratio, 1.0 / 3.0, 0.01);

  const std::vector<DepthView> views = {TopDownView()};
  auto seen = EvaluateMesh(gt, pred, {}, &views);
  ASSERT_TRUE(seen.ok()) << seen.status().ToString();
  EXPECT_EQ(seen->completion_ratio, 1.0);
  EXPECT_NEAR(double(seen->num_gt_samples_evaluated), seen->num_gt_samples / 3.0, 0.01 * seen->num_gt_samples);
  EXPECT_EQ(seen->num_gt_samples, all->num_gt_samples);
  EXPECT_DOUBLE_EQ(seen->accuracy_m, all->accuracy_m);  // accuracy uses all GT

  const std::vector<DepthView> none;
  EXPECT_FALSE(EvaluateMesh(gt, pred, {}, &none).ok());
}

TEST(EvaluateMesh, RoomSizedMeshTakesSeconds) {
  // A 2 x 1.5 x 1 m box (13 m^2) sampled at the default density (~260k
  // samples per mesh), against a copy shifted by 2 cm.
  auto box = [](float dz) {
    TriangleMesh m;
    m.Append(Plane(0, 2, 0, 1.5f, dz, 20));
    m.Append(Plane(0, 2, 0, 1.5f, 1 + dz, 20));
    for (float x : {0.0f, 2.0f}) {
      TriangleMesh wall = Plane(0, 1.5f, dz, 1 + dz, 0, 20);  // in (y, z) -> rotate into x = const
      for (Eigen::Vector3f& v : wall.vertices) v = Eigen::Vector3f(x, v.x(), v.y());
      m.Append(wall);
    }
    for (float y : {0.0f, 1.5f}) {
      TriangleMesh wall = Plane(0, 2, dz, 1 + dz, 0, 20);
      for (Eigen::Vector3f& v : wall.vertices) v = Eigen::Vector3f(v.x(), y, v.y());
      m.Append(wall);
    }
    return m;
  };
  const TriangleMesh gt = box(0.0f), pred = box(0.02f);
  EXPECT_NEAR(gt.SurfaceArea(), 13.0, 1e-3);
  const auto start = std::chrono::steady_clock::now();
  auto r = EvaluateMesh(gt, pred);
  const double seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  ASSERT_TRUE(r.ok()) << r.status().ToString();
  std::cout << "mesh metrics on 13 m^2 (" << r->num_gt_samples << " + " << r->num_pred_samples
            << " samples): " << seconds << " s, accuracy " << r->accuracy_m << " m\n";
  RecordProperty("seconds", std::to_string(seconds));
  EXPECT_GT(r->num_gt_samples, 250000u);
  EXPECT_LT(r->accuracy_m, 0.021);
  EXPECT_GT(r->accuracy_m, 0.005);
  EXPECT_LT(seconds, 30.0);
}

}  // namespace
}  // namespace tandem::eval
