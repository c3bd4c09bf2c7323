// Photometric calibration of the VO input (DSO's model I = G(t V L)):
// the inverse response and vignette undo the renderer's model, calibration
// files are read as DSO/TUM-monoVO writes them, and a sensor-sized vignette
// follows the dataset's rectification instead of being dropped.
#include <cmath>
#include <cstdio>
#include <string>

#include <gtest/gtest.h>

#include "tandem/common/camera.h"
#include "tandem/common/io.h"
#include "tandem/vo/photometric.h"
#include "test_utils.h"

namespace tandem::vo {
namespace {

// The EuRoC cam0 calibration (sensor.yaml of V1_01).
DistortedCamera EurocCam0() {
  DistortedCamera c;
  c.pinhole = PinholeCamera{458.654, 457.296, 367.215, 248.375, 752, 480};
  c.model = DistortionModel::kRadTan;
  c.coeffs = {-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05};
  return c;
}

TEST(PhotometricTest, GammaAndCos4UndoTheRenderersModel) {
  const int w = 64, h = 48;
  const double f = 50.0, cx = 31.5, cy = 23.5, gamma = 2.2, s = 0.4;
  auto calib = PhotometricCalibration::FromGammaAndCos4(gamma, s, w, h, f, cx, cy);
  ASSERT_TRUE(calib.ok()) << calib.status().ToString();
  ImageF observed(w, h), radiance(w, h);
  for (int y = 0; y < h; ++y) {
    for (int x = 0; x < w; ++x) {
      const double L = 40.0 + 3.0 * x + 2.0 * y;  // linear, <= 255
      const double r2 = ((x - cx) * (x - cx) + (y - cy) * (y - cy)) / (f * f);
      const double V = 1.0 - s * (1.0 - 1.0 / ((1.0 + r2) * (1.0 + r2)));
      radiance(x, y) = float(L);
      observed(x, y) = float(255.0 * std::pow(V * L / 255.0, 1.0 / gamma));
    }
  }
  const ImageF corrected = calib->Apply(observed);
  double worst = 0.0;
  for (size_t i = 0; i < corrected.size(); ++i) {
    worst = std::max(worst, std::abs(double(corrected.data()[i]) - radiance.data()[i]) / radiance.data()[i]);
  }
  std::printf("largest relative error after correction: %.2e\n", worst);
  // The 256-entry table is interpolated linearly: measured 3.5e-5.
  EXPECT_LT(worst, 1e-3);
  // Without correction the corner is off by far more (a test that can fail).
  EXPECT_GT(std::abs(observed(0, 0) - radiance(0, 0)) / radiance(0, 0), 0.2);
}

TEST(PhotometricTest, ReadsDsoCalibrationFilesAndNamesBadOnes) {
  const std::string dir = testing::MakeTempDir("photometric");
  std::string pcalib;
  for (int i = 0; i < 256; ++i) pcalib += std::to_string(255.0 * (i / 255.0) * (i / 255.0)) + " ";
  ASSERT_TRUE(WriteFile(dir + "/pcalib.txt", pcalib).ok());
  ImageU16 vignette(8, 4);
  for (int y = 0; y < 4; ++y) {
    for (int x = 0; x < 8; ++x) vignette(x, y) = uint16_t(x < 4 ? 65535 : 32768);
  }
  ASSERT_TRUE(WritePng(dir + "/vignette.png", vignette).ok());
  auto calib = PhotometricCalibration::FromFiles(dir + "/pcalib.txt", dir + "/vignette.png");
  ASSERT_TRUE(calib.ok()) << calib.status().ToString();
  EXPECT_EQ(calib->vignette_width(), 8);
  EXPECT_EQ(calib->vignette_height(), 4);
  ImageF image(8, 4, 127.5f);
  const ImageF out = calib->Apply(image);
  const float expected = float(255.0 * 0.25);  // G^-1(127.5) = 255 (0.5)^2
  EXPECT_NEAR(out(0, 0), expected, 0.5f);
  EXPECT_NEAR(out(7, 3), expected / (32768.0f / 65535.0f), 1.0f);

  ASSERT_TRUE(WriteFile(dir + "/short.txt", "0 1 2 3").ok());
  auto bad = PhotometricCalibration::FromFiles(dir + "/short.txt", "");
  ASSERT_FALSE(bad.ok());
  EXPECT_NE(bad.status().message().find("256"), std::string::npos) << bad.status().message();
  EXPECT_FALSE(PhotometricCalibration::FromFiles("", dir + "/missing.png").ok());
}

TEST(PhotometricTest, SensorSizedVignetteFollowsTheRectification) {
  auto rectifier = Rectifier::Create(EurocCam0(), 640, 480);
  ASSERT_TRUE(rectifier.ok()) << rectifier.status().ToString();
  const std::string dir = testing::MakeTempDir("photometric-rect");
  // A vignette that falls off with the raw column, 752x480 like the sensor.
  ImageU16 raw(752, 480);
  for (int y = 0; y < 480; ++y) {
    for (int x = 0; x < 752; ++x) raw(x, y) = uint16_t(65535.0 * (1.0 - 0.5 * x / 751.0));
  }
  ASSERT_TRUE(WritePng(dir + "/vignette.png", raw).ok());
  auto calib = PhotometricCalibration::FromFiles("", dir + "/vignette.png");
  ASSERT_TRUE(calib.ok());

  // Without the rectifier the sizes cannot be reconciled: a clear error.
  PhotometricCalibration unfit = *calib;
  const Status s = unfit.FitVignetteTo(rectifier->target());
  EXPECT_EQ(s.code(), StatusCode::kInvalidArgument);
  EXPECT_NE(s.message().find("752x480"), std::string::npos) << s.message();
  EXPECT_NE(s.message().find("640x480"), std::string::npos) << s.message();

  ASSERT_TRUE(calib->FitVignetteTo(rectifier->target(), &*rectifier).ok());
  EXPECT_EQ(calib->vignette_width(), 640);
  EXPECT_EQ(calib->vignette_height(), 480);
  // At each checked output pixel the correction is the vignette at the raw
  // pixel that the rectification samples there.
  ImageF ones(640, 480, 100.0f);
  const ImageF out = calib->Apply(ones);
  for (int y : {20, 240, 460}) {
    for (int x : {20, 320, 620}) {
      const Eigen::Vector2f src = rectifier->SourcePixel(x, y);
      const double V = 1.0 - 0.5 * src.x() / 751.0;
      EXPECT_NEAR(out(x, y), 100.0 / V, 0.05 * 100.0 / V) << x << "," << y;
    }
  }
}

}  // namespace
}  // namespace tandem::vo
