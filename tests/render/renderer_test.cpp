#include "tandem/render/renderer.h"

#include <cmath>
#include <cstring>

#include <gtest/gtest.h>

#include "tandem/render/scene.h"
#include "tandem/render/trajectory.h"

namespace tandem::render {
namespace {

PinholeCamera SmallCamera(int w = 160, int h = 120) { return DefaultCamera().Resized(w, h); }

// Camera at `position` looking at `target` (x right, y down, z forward; world z up).
SE3 LookAt(const Vec3& position, const Vec3& target) {
  const Vec3 z = (target - position).normalized();
  const Vec3 x = z.cross(Vec3::UnitZ()).normalized();
  Mat3 R;
  R << x, z.cross(x), z;
  return SE3(R, position);
}

Scene EmptyRoom(uint64_t seed) {
  SceneOptions o;
  o.min_objects = o.max_objects = 0;
  return GenerateScene(o, seed).value();
}

// Closest point on triangle abc to p (Ericson, Real-Time Collision Detection 5.1.5).
Vec3 ClosestOnTriangle(const Vec3& p, const Vec3& a, const Vec3& b, const Vec3& c) {
  const Vec3 ab = b - a, ac = c - a, ap = p - a;
  const double d1 = ab.dot(ap), d2 = ac.dot(ap);
  if (d1 <= 0 && d2 <= 0) return a;
  const Vec3 bp = p - b;
  const double d3 = ab.dot(bp), d4 = ac.dot(bp);
  if (d3 >= 0 && d4 <= d3) return b;
  const double vc = d1 * d4 - d3 * d2;
  if (vc <= 0 && d1 >= 0 && d3 <= 0) return a + ab * (d1 / (d1 - d3));
  const Vec3 cp = p - c;
  const double d5 = ab.dot(cp), d6 = ac.dot(cp);
  if (d6 >= 0 && d5 <= d6) return c;
  const double vb = d5 * d2 - d1 * d6;
  if (vb <= 0 && d2 >= 0 && d6 <= 0) return a + ac * (d2 / (d2 - d6));
  const double va = d3 * d6 - d5 * d4;
  if (va <= 0 && (d4 - d3) >= 0 && (d5 - d6) >= 0) return b + (c - b) * ((d4 - d3) / ((d4 - d3) + (d5 - d6)));
  const double denom = 1.0 / (va + vb + vc);
  return a + ab * (vb * denom) + ac * (vc * denom);
}

// (a) Known answer: a tilted camera over an empty room's floor sees depth
// z = t where p + t R (xn, yn, 1) meets the plane z = 0.
TEST(renderRenderer, FloorDepthMatchesAnalyticPlane) {
  const Scene scene = EmptyRoom(4);
  const Eigen::Vector3d& L = scene.room_size_m();
  const PinholeCamera camera = SmallCamera();
  const Vec3 position(L.x() / 2, L.y() / 2, 1.4);
  const SE3 T_world_cam = LookAt(position, Vec3(L.x() / 2 + 1.0, L.y() / 2 + 0.4, 0.0));
  const RenderedFrame frame = Renderer(scene, camera).Render(T_world_cam);
  const Mat3 R = T_world_cam.rotation();
  double max_error = 0;
  int checked = 0;
  for (int y = 0; y < camera.height; ++y) {
    for (int x = 0; x < camera.width; ++x) {
      const Vec3 d = R * Vec3((x - camera.cx) / camera.fx, (y - camera.cy) / camera.fy, 1.0);
      if (d.z() >= -1e-3) continue;
      const double t = -position.z() / d.z();
      const Vec3 hit = position + t * d;
      if (hit.x() < 0.05 || hit.y() < 0.05 || hit.x() > L.x() - 0.05 || hit.y() > L.y() - 0.05) continue;
      max_error = std::max(max_error, std::abs(double(frame.depth(x, y)) - t));
      ++checked;
    }
  }
  EXPECT_GT(checked, camera.width * camera.height / 2);
  EXPECT_LT(max_error, 1e-4);
}

TEST(renderRenderer, WallDepthMatchesAnalyticPlane) {
  const Scene scene = EmptyRoom(9);
  const Eigen::Vector3d& L = scene.room_size_m();
  const PinholeCamera camera = SmallCamera();
  const Vec3 position(L.x() - 1.5, L.y() / 2, 1.5);
  const SE3 T_world_cam = LookAt(position, Vec3(L.x(), L.y() / 2 + 0.3, 1.3));
  const RenderedFrame frame = Renderer(scene, camera).Render(T_world_cam);
  const Mat3 R = T_world_cam.rotation();
  double max_error = 0;
  int checked = 0;
  for (int y = 0; y < camera.height; ++y) {
    for (int x = 0; x < camera.width; ++x) {
      const Vec3 d = R * Vec3((x - camera.cx) / camera.fx, (y - camera.cy) / camera.fy, 1.0);
      const double t = (L.x() - position.x()) / d.x();
      const Vec3 hit = position + t * d;
      if (hit.y() < 0.05 || hit.y() > L.y() - 0.05 || hit.z() < 0.05 || hit.z() > L.z() - 0.05) continue;
      max_error = std::max(max_error, std::abs(double(frame.depth(x, y)) - t));
      ++checked;
    }
  }
  EXPECT_GT(checked, camera.width * camera.height / 2);
  EXPECT_LT(max_error, 1e-4);
}

// (b) Determinism: same seed -> identical bytes (also across thread counts);
// another seed -> another image.
TEST(renderRenderer, DeterministicAcrossRunsAndThreadCounts) {
  const PinholeCamera camera = SmallCamera();
  const Scene a = GenerateScene(SceneOptions{}, 21).value();
  const Scene b = GenerateScene(SceneOptions{}, 21).value();
  const Scene c = GenerateScene(SceneOptions{}, 22).value();
  const std::vector<SE3> poses = GenerateTrajectory(a, TrajectoryOptions{}, 21).value();
  RenderOptions one, three;
  one.num_threads = 1;
  three.num_threads = 3;
  const RenderedFrame fa = Renderer(a, camera, one).Render(poses[10]);
  const RenderedFrame fb = Renderer(b, camera, three).Render(poses[10]);
  const RenderedFrame fc = Renderer(c, camera, one).Render(poses[10]);
  ASSERT_EQ(fa.rgb.size(), fb.rgb.size());
  EXPECT_EQ(0, std::memcmp(fa.rgb.data(), fb.rgb.data(), fa.rgb.size() * sizeof(Rgb8)));
  EXPECT_EQ(0, std::memcmp(fa.depth.data(), fb.depth.data(), fa.depth.size() * sizeof(float)));
  EXPECT_NE(0, std::memcmp(fa.rgb.data(), fc.rgb.data(), fa.rgb.size() * sizeof(Rgb8)));
  // Noise is seeded too.
  PhotometricParams noisy;
  noisy.noise_sigma = 3.0;
  noisy.noise_seed = 99;
  const RenderedFrame na = Renderer(a, camera, one).Render(poses[10], noisy);
  const RenderedFrame nb = Renderer(b, camera, three).Render(poses[10], noisy);
  EXPECT_EQ(0, std::memcmp(na.rgb.data(), nb.rgb.data(), na.rgb.size() * sizeof(Rgb8)));
}

// Mean absolute grey difference of frame i warped into frame j with frame
// i's depth and the relative pose T_j_i, over pixels visible in both.
double WarpError(const RenderedFrame& fi, const RenderedFrame& fj, const SE3& T_j_i, const PinholeCamera& camera,
                 int* num_valid) {
  const ImageF gi = ToGray(fi.rgb), gj = ToGray(fj.rgb);
  double sum = 0;
  int n = 0;
  for (int y = 0; y < camera.height; ++y) {
    for (int x = 0; x < camera.width; ++x) {
      const float d = fi.depth(x, y);
      if (!IsValidDepth(d)) continue;
      const Vec3 p_j = T_j_i * camera.Unproject(x, y, d);
      if (p_j.z() <= 0.05) continue;
      const Eigen::Vector2d uv = camera.Project(p_j);
      if (uv.x() < 0 || uv.y() < 0 || uv.x() > camera.width - 1 || uv.y() > camera.height - 1) continue;
      // Occlusion: frame j must see the same surface there.
      const float dj = fj.depth(int(std::lround(uv.x())), int(std::lround(uv.y())));
      if (!IsValidDepth(dj) || std::abs(dj - p_j.z()) > 0.02 * p_j.z()) continue;
      sum += std::abs(SampleBilinear(gj, float(uv.x()), float(uv.y())) - gi(x, y));
      ++n;
    }
  }
  *num_valid = n;
  return n > 0 ? sum / n : 1e9;
}

// (c) Photometric consistency: the clean renderer is view-independent, so
// warping with ground truth leaves only resampling error.
TEST(renderRenderer, WarpingWithGroundTruthIsPhotoConsistent) {
  const PinholeCamera camera = SmallCamera(320, 240);
  double worst = 0, best_wrong = 1e9;
  for (uint64_t seed : {5, 6}) {
    const Scene scene = GenerateScene(SceneOptions{}, seed).value();
    TrajectoryOptions to;
    to.num_frames = 40;
    const std::vector<SE3> poses = GenerateTrajectory(scene, to, seed).value();
    const Renderer renderer(scene, camera);
    for (int i : {0, 30}) {
      const int j = i + 5;
      const RenderedFrame fi = renderer.Render(poses[size_t(i)]);
      const RenderedFrame fj = renderer.Render(poses[size_t(j)]);
      const SE3 T_j_i = poses[size_t(j)].inverse() * poses[size_t(i)];
      int valid = 0;
      const double error = WarpError(fi, fj, T_j_i, camera, &valid);
      EXPECT_GT(valid, camera.width * camera.height / 2) << "seed " << seed << " frame " << i;
      // A wrong pose: 3 cm sideways and 1 degree of yaw.
      const SE3 wrong = SE3(ExpSO3(Vec3(0, 0.0175, 0)), Vec3(0.03, 0, 0)) * T_j_i;
      int wrong_valid = 0;
      const double wrong_error = WarpError(fi, fj, wrong, camera, &wrong_valid);
      std::printf("seed %llu frames %d->%d: warp error %.3f (wrong pose %.3f) over %d px\n",
                  static_cast<unsigned long long>(seed), i, j, error, wrong_error, valid);
      worst = std::max(worst, error);
      best_wrong = std::min(best_wrong, wrong_error);
    }
  }
  // Measured 2.8-3.4 grey levels at 320x240 (median ~0.3: the mean is
  // dominated by bilinear resampling of sharp tile grout and object edges;
  // 1.5 at 640x480); a pose 3 cm / 1 degree off gives ~23.
  EXPECT_LT(worst, 5.0);
  EXPECT_GT(best_wrong, 3.0 * worst);
}

// (e) Every back-projected depth pixel lies on the ground-truth mesh.
TEST(renderRenderer, DepthPointsLieOnTheMesh) {
  const Scene scene = GenerateScene(SceneOptions{}, 8).value();
  const std::vector<SE3> poses = GenerateTrajectory(scene, TrajectoryOptions{}, 8).value();
  const PinholeCamera camera = SmallCamera();
  const RenderedFrame frame = Renderer(scene, camera).Render(poses[50]);
  const TriangleMesh& mesh = scene.mesh();
  double worst = 0;
  int checked = 0;
  for (int y = 3; y < camera.height; y += 9) {
    for (int x = 3; x < camera.width; x += 9) {
      const float d = frame.depth(x, y);
      ASSERT_TRUE(IsValidDepth(d)) << "hole at " << x << "," << y;
      const Vec3 p = poses[50] * camera.Unproject(x, y, d);
      double best = 1e30;
      for (const Eigen::Vector3i& t : mesh.triangles) {
        const Vec3 q = ClosestOnTriangle(p, mesh.vertices[size_t(t[0])].cast<double>(),
                                         mesh.vertices[size_t(t[1])].cast<double>(),
                                         mesh.vertices[size_t(t[2])].cast<double>());
        best = std::min(best, (q - p).squaredNorm());
      }
      worst = std::max(worst, std::sqrt(best));
      ++checked;
    }
  }
  EXPECT_GT(checked, 200);
  EXPECT_LT(worst, 1e-3);
  // Inside a closed room every pixel sees something.
  EXPECT_EQ(CountValid(frame.depth), frame.depth.size());
}

// (f) Photometric parameters change the image as modelled.
TEST(renderRenderer, PhotometricParamsActAsModelled) {
  const Scene scene = GenerateScene(SceneOptions{}, 12).value();
  const std::vector<SE3> poses = GenerateTrajectory(scene, TrajectoryOptions{}, 12).value();
  const PinholeCamera camera = SmallCamera();
  const Renderer renderer(scene, camera);
  const RenderedFrame clean = renderer.Render(poses[0]);
  auto channel = [](const RenderedFrame& f, size_t i) { return double(reinterpret_cast<const uint8_t*>(f.rgb.data())[i]); };
  const size_t n = 3 * clean.rgb.size();

  PhotometricParams p;
  p.exposure_gain = 0.5;
  const RenderedFrame dark = renderer.Render(poses[0], p);
  for (size_t i = 0; i < n; i += 7) {
    if (channel(clean, i) < 250) {
      EXPECT_NEAR(channel(dark, i), 0.5 * channel(clean, i), 1.01) << i;
    }
  }

  p = PhotometricParams{};
  p.vignetting_strength = 0.6;
  const RenderedFrame vignetted = renderer.Render(poses[0], p);
  const double xn = (0 - camera.cx) / camera.fx, yn = (0 - camera.cy) / camera.fy;
  const double cos2 = 1.0 / (1.0 + xn * xn + yn * yn);
  const double corner_factor = 1.0 - 0.6 * (1.0 - cos2 * cos2);
  EXPECT_NEAR(channel(vignetted, 1), corner_factor * channel(clean, 1), 1.01);  // pixel (0,0), green
  const size_t centre = 3 * (size_t(camera.height / 2) * camera.width + camera.width / 2);
  EXPECT_NEAR(channel(vignetted, centre), channel(clean, centre), 1.01);

  p = PhotometricParams{};
  p.gamma = 2.2;
  const RenderedFrame gamma = renderer.Render(poses[0], p);
  for (size_t i = 0; i < n; i += 11) {
    const double c = channel(clean, i);
    if (c > 40) {
      EXPECT_NEAR(channel(gamma, i), 255.0 * std::pow(c / 255.0, 1.0 / 2.2), 1.6) << i;
    }
  }

  p = PhotometricParams{};
  p.noise_sigma = 4.0;
  p.noise_seed = 3;
  const RenderedFrame noisy = renderer.Render(poses[0], p);
  double sum = 0, sum_sq = 0;
  int count = 0;
  for (size_t i = 0; i < n; ++i) {
    const double c = channel(clean, i);
    if (c < 20 || c > 235) continue;  // away from clipping
    const double e = channel(noisy, i) - c;
    sum += e;
    sum_sq += e * e;
    ++count;
  }
  ASSERT_GT(count, 1000);
  EXPECT_NEAR(sum / count, 0.0, 0.2);
  EXPECT_NEAR(std::sqrt(sum_sq / count), 4.0, 0.4);  // rounding adds ~1/12 level^2
}

TEST(renderRenderer, MotionBlurAveragesViewsAndKeepsDepth) {
  const Scene scene = GenerateScene(SceneOptions{}, 13).value();
  const std::vector<SE3> poses = GenerateTrajectory(scene, TrajectoryOptions{}, 13).value();
  const PinholeCamera camera = SmallCamera();
  const Renderer renderer(scene, camera);
  const RenderedFrame sharp = renderer.Render(poses[5]);
  const RenderedFrame same = renderer.RenderBlurred(poses[5], {poses[5], poses[5], poses[5]});
  const RenderedFrame blurred = renderer.RenderBlurred(poses[5], {poses[0], poses[5], poses[10]});
  double same_diff = 0, blur_diff = 0;
  const uint8_t* s = reinterpret_cast<const uint8_t*>(sharp.rgb.data());
  const uint8_t* a = reinterpret_cast<const uint8_t*>(same.rgb.data());
  const uint8_t* b = reinterpret_cast<const uint8_t*>(blurred.rgb.data());
  for (size_t i = 0; i < 3 * sharp.rgb.size(); ++i) {
    same_diff = std::max(same_diff, std::abs(double(s[i]) - a[i]));
    blur_diff += std::abs(double(s[i]) - b[i]);
  }
  EXPECT_LE(same_diff, 1.0);
  EXPECT_GT(blur_diff / (3.0 * sharp.rgb.size()), 0.5);
  EXPECT_EQ(0, std::memcmp(sharp.depth.data(), blurred.depth.data(), sharp.depth.size() * sizeof(float)));
}

TEST(renderRenderer, GrayOutputAndValidation) {
  const Scene scene = EmptyRoom(1);
  RenderOptions options;
  options.compute_gray = true;
  const RenderedFrame f = Renderer(scene, SmallCamera(), options)
                              .Render(LookAt(Vec3(2, 2, 1.5), Vec3(3, 2.5, 1.0)));
  ASSERT_EQ(f.gray.width(), 160);
  EXPECT_FLOAT_EQ(f.gray(10, 10), ToGray(f.rgb)(10, 10));

  PhotometricParams p;
  p.gamma = 0.0;
  EXPECT_NE(p.Validate().message().find("gamma"), std::string::npos);
  p = PhotometricParams{};
  p.vignetting_strength = 1.5;
  EXPECT_NE(p.Validate().message().find("vignetting_strength"), std::string::npos);
  p = PhotometricParams{};
  p.exposure_gain = -1;
  EXPECT_NE(p.Validate().message().find("exposure_gain"), std::string::npos);
  p = PhotometricParams{};
  p.noise_sigma = -1;
  EXPECT_NE(p.Validate().message().find("noise_sigma"), std::string::npos);
  EXPECT_TRUE(PhotometricParams{}.Validate().ok());
  RenderOptions r;
  r.num_threads = -2;
  EXPECT_NE(r.Validate().message().find("num_threads"), std::string::npos);
  r = RenderOptions{};
  r.near_plane_m = 0;
  EXPECT_NE(r.Validate().message().find("near_plane_m"), std::string::npos);
}

}  // namespace
}  // namespace tandem::render
