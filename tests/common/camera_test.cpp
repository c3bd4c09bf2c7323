#include "tandem/common/camera.h"

#include <gtest/gtest.h>

namespace tandem {
namespace {

DistortedCamera EurocCam0() {
  DistortedCamera cam;
  cam.pinhole = {458.654, 457.296, 367.215, 248.375, 752, 480};
  cam.model = DistortionModel::kRadTan;
  cam.coeffs = {-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05};
  return cam;
}

DistortedCamera Fisheye() {
  DistortedCamera cam;
  cam.pinhole = {190.97, 190.97, 254.93, 256.89, 512, 512};  // TUM-VI-like equidistant lens
  cam.model = DistortionModel::kEquidistant;
  cam.coeffs = {0.0034823, 0.000715, -0.0020532, 0.00020293};
  return cam;
}

// Distort -> undistort on a grid of raw pixels must come back within 1e-3 px.
// Pixels further than max_radius_px from the principal point (beyond a
// fisheye's 90-degree half angle, which no z = 1 ray reaches) are skipped.
void ExpectPixelRoundTrip(const DistortedCamera& cam, double max_radius_px = 1e9) {
  double worst = 0;
  int checked = 0;
  for (int v = 0; v < cam.pinhole.height; v += 8) {
    for (int u = 0; u < cam.pinhole.width; u += 8) {
      if (std::hypot(u - cam.pinhole.cx, v - cam.pinhole.cy) > max_radius_px) continue;
      ++checked;
      const Eigen::Vector3d ray = cam.PixelToRay(u, v);
      const Eigen::Vector2d back = cam.ProjectToPixel(ray * 2.5);
      worst = std::max(worst, (back - Eigen::Vector2d(u, v)).norm());
    }
  }
  EXPECT_LT(worst, 1e-3) << DistortionModelName(cam.model);
  EXPECT_GT(checked, 1000);
}

TEST(CameraTest, RadTanRoundTrip) { ExpectPixelRoundTrip(EurocCam0()); }
TEST(CameraTest, EquidistantRoundTrip) {
  // theta_d of 1.4 rad (80 degrees) is about 270 px for this lens.
  ExpectPixelRoundTrip(Fisheye(), 1.4 * 190.97);
}

TEST(CameraTest, DistortionActuallyDistorts) {
  // A check that the round trip is not trivially the identity.
  const DistortedCamera cam = EurocCam0();
  const Eigen::Vector2d corner(0.6, 0.45);
  EXPECT_GT((cam.Distort(corner) - corner).norm(), 0.05);
}

TEST(CameraTest, PinholeProjectUnproject) {
  const PinholeCamera K{500, 480, 320, 240, 640, 480};
  const Eigen::Vector3d p = K.Unproject(100.5, 37.25, 3.0);
  EXPECT_NEAR(p.z(), 3.0, 1e-12);
  const Eigen::Vector2d uv = K.Project(p);
  EXPECT_NEAR(uv.x(), 100.5, 1e-9);
  EXPECT_NEAR(uv.y(), 37.25, 1e-9);
}

TEST(CameraTest, ScalingFollowsPixelCentreConvention) {
  const PinholeCamera K{500, 480, 319.5, 239.5, 640, 480};
  const PinholeCamera half = K.AtLevel(1);
  EXPECT_EQ(half.width, 320);
  EXPECT_DOUBLE_EQ(half.fx, 250);
  EXPECT_DOUBLE_EQ(half.cx, 159.5);  // the centre stays the centre
  // A point projects to the same place in both, modulo the pixel mapping.
  const Eigen::Vector3d p(0.3, -0.2, 2.0);
  const Eigen::Vector2d a = K.Project(p), b = half.Project(p);
  EXPECT_NEAR((a.x() + 0.5) / 2 - 0.5, b.x(), 1e-12);
  const PinholeCamera r = K.Resized(160, 120);
  EXPECT_DOUBLE_EQ(r.fy, 120);
  EXPECT_DOUBLE_EQ(r.cy, 59.5);
}

TEST(CameraTest, ValidateNamesTheField) {
  DistortedCamera cam = EurocCam0();
  cam.coeffs.resize(3);
  const Status s = cam.Validate();
  EXPECT_FALSE(s.ok());
  EXPECT_NE(s.message().find("radial-tangential"), std::string::npos) << s.message();
  PinholeCamera bad{0, 1, 1, 1, 10, 10};
  EXPECT_NE(bad.Validate().message().find("fx"), std::string::npos);
}

TEST(CameraTest, RectifyEurocToPinhole640x480) {
  const DistortedCamera cam = EurocCam0();
  auto rect = Rectifier::Create(cam, 640, 480);
  ASSERT_TRUE(rect.ok()) << rect.status().ToString();
  const PinholeCamera& K = rect->target();
  EXPECT_EQ(K.width, 640);
  EXPECT_EQ(K.height, 480);
  // Every target pixel samples inside the raw image (crop policy).
  for (int y = 0; y < K.height; ++y) {
    for (int x = 0; x < K.width; ++x) {
      const Eigen::Vector2f p = rect->SourcePixel(x, y);
      ASSERT_TRUE(p.x() >= 0 && p.y() >= 0 && p.x() <= 751 && p.y() <= 479) << x << "," << y;
    }
  }
  // The crop is tight: widening the view by 3 % would leave the raw image.
  const Eigen::Vector3d ray = K.Unproject(-0.5 - 0.03 * K.width, K.cy, 1.0);
  const Eigen::Vector2d outside = cam.ProjectToPixel(ray);
  EXPECT_LT(outside.x(), 0.0);
  // The geometry is consistent: a 3D point lands where both models say.
  const Eigen::Vector3d p(0.2, -0.15, 1.7);
  const Eigen::Vector2d t = K.Project(p);
  const Eigen::Vector2f s = rect->SourcePixel(int(std::lround(t.x())), int(std::lround(t.y())));
  const Eigen::Vector2d raw = cam.ProjectToPixel(K.Unproject(std::lround(t.x()), std::lround(t.y()), 1.0));
  EXPECT_LT((s.cast<double>() - raw).norm(), 1e-3);
}

TEST(CameraTest, RectifyKeepKAndRemap) {
  DistortedCamera cam;
  cam.pinhole = {100, 100, 49.5, 39.5, 100, 80};
  auto rect = Rectifier::Create(cam, 50, 40, RectifyPolicy::kKeepK);
  ASSERT_TRUE(rect.ok());
  ImageF img(100, 80);
  for (int y = 0; y < 80; ++y)
    for (int x = 0; x < 100; ++x) img(x, y) = float(x);
  const ImageF out = rect->Apply(img);
  // Without distortion, halving maps target x to raw 2x + 0.5.
  EXPECT_NEAR(out(10, 10), 20.5f, 1e-4);
}

}  // namespace
}  // namespace tandem
