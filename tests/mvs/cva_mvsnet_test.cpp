// The project's CVA-MVSNet with random weights: options, shapes, the cached
// feature path and the errors for bad inputs.
#include <cmath>
#include <random>

#include <gtest/gtest.h>

#include "tandem/mvs/cva_mvsnet.h"

namespace tandem::mvs {
namespace {

ImageRgb RandomImage(int w, int h, std::mt19937* rng) {
  ImageRgb img(w, h);
  std::uniform_int_distribution<int> u(0, 255);
  for (Rgb8& p : img.pixels()) p = Rgb8{uint8_t(u(*rng)), uint8_t(u(*rng)), uint8_t(u(*rng))};
  return img;
}

MvsWindow RandomWindow(int views, int w, int h, uint32_t seed) {
  std::mt19937 rng(seed);
  MvsWindow win;
  win.camera = PinholeCamera{0.8 * w, 0.8 * w, 0.5 * (w - 1), 0.5 * (h - 1), w, h};
  win.depth_min_m = 0.5;
  win.depth_max_m = 5.0;
  std::uniform_real_distribution<double> u(-1.0, 1.0);
  for (int v = 0; v < views; ++v) {
    win.images.push_back(RandomImage(w, h, &rng));
    Vec6 xi;
    xi << 0.2 * u(rng), 0.1 * u(rng), 0.1 * u(rng), 0.05 * u(rng), 0.05 * u(rng), 0.05 * u(rng);
    win.T_world_cam.push_back(SE3::Exp(xi));
  }
  return win;
}

MvsOptions SmallOptions() {
  MvsOptions o;
  o.planes_per_stage = {8, 4, 4};
  o.num_views = 3;
  return o;
}

TEST(MvsNetworkTest, PredictsAFullResolutionDepthMap) {
  for (bool aggregation : {true, false}) {
    MvsOptions o = SmallOptions();
    o.view_aggregation = aggregation;
    auto net = CvaMvsNet::Create(o);
    ASSERT_TRUE(net.ok()) << net.status().ToString();
    const MvsWindow win = RandomWindow(3, 64, 32, 1);
    auto out = (*net)->Predict(win);
    ASSERT_TRUE(out.ok()) << out.status().ToString();
    ASSERT_EQ(out->depth.width(), 64);
    ASSERT_EQ(out->depth.height(), 32);
    ASSERT_EQ(out->confidence.width(), 64);
    for (size_t i = 0; i < out->depth.size(); ++i) {
      ASSERT_TRUE(std::isfinite(out->depth.data()[i]));
      // Stage 3 planes lie within 2 stage-1 intervals of [min, max].
      ASSERT_GT(out->depth.data()[i], 0.0f);
      ASSERT_LT(out->depth.data()[i], 5.0f + 2 * 4.5f / 7);
      ASSERT_GE(out->confidence.data()[i], 0.0f);
      ASSERT_LE(out->confidence.data()[i], 1.0f + 1e-5f);
    }
  }
}

TEST(MvsNetworkTest, WeightNamesFollowTheOptions) {
  MvsOptions o = SmallOptions();
  auto with = CvaMvsNet::Create(o);
  o.view_aggregation = false;
  auto without = CvaMvsNet::Create(o);
  ASSERT_TRUE(with.ok() && without.ok());
  auto has = [](const MvsWeights& w, const std::string& name) {
    for (const auto& n : w.names())
      if (n == name) return true;
    return false;
  };
  const MvsWeights a = (*with)->weights(), b = (*without)->weights();
  EXPECT_TRUE(has(a, "stage1.aggregation.conv0.weight"));
  EXPECT_TRUE(has(a, "stage3.regularization.deconv11.bn.running_var"));
  EXPECT_TRUE(has(a, "feature.skip3.bias"));
  EXPECT_FALSE(has(b, "stage1.aggregation.conv0.weight"));
  EXPECT_GT(a.num_tensors(), b.num_tensors());
  // The same weights load into a new network and give the same depth.
  auto copy = CvaMvsNet::Create(SmallOptions(), a);
  ASSERT_TRUE(copy.ok()) << copy.status().ToString();
  const MvsWindow win = RandomWindow(3, 32, 32, 2);
  auto d0 = (*with)->Predict(win);
  auto d1 = (*copy)->Predict(win);
  ASSERT_TRUE(d0.ok() && d1.ok());
  for (size_t i = 0; i < d0->depth.size(); ++i) ASSERT_NEAR(d0->depth.data()[i], d1->depth.data()[i], 1e-4);
  // Weights of one configuration do not load into the other.
  auto wrong = CvaMvsNet::Create(o, a);
  ASSERT_FALSE(wrong.ok());
  EXPECT_NE(wrong.status().message().find("aggregation"), std::string::npos) << wrong.status().message();
}

TEST(MvsNetworkTest, CachedFeaturesGiveTheSameDepth) {
  auto net = CvaMvsNet::Create(SmallOptions());
  ASSERT_TRUE(net.ok());
  MvsWindow win = RandomWindow(3, 64, 64, 3);
  auto direct = (*net)->Predict(win);
  ASSERT_TRUE(direct.ok()) << direct.status().ToString();
  std::vector<MvsFeatures> features;
  for (const ImageRgb& img : win.images) {
    auto f = (*net)->ComputeFeatures(img);
    ASSERT_TRUE(f.ok()) << f.status().ToString();
    EXPECT_EQ(f->width(), 64);
    features.push_back(*f);
  }
  win.images.clear();  // only the geometry is needed now
  auto cached = (*net)->PredictFromFeatures(win, features);
  ASSERT_TRUE(cached.ok()) << cached.status().ToString();
  for (size_t i = 0; i < direct->depth.size(); ++i) {
    ASSERT_NEAR(direct->depth.data()[i], cached->depth.data()[i], 1e-5);
  }
  features.pop_back();
  EXPECT_EQ((*net)->PredictFromFeatures(win, features).status().code(), StatusCode::kInvalidArgument);
}

TEST(MvsNetworkTest, BadInputsAreErrorsThatSayWhy) {
  auto net = CvaMvsNet::Create(SmallOptions());
  ASSERT_TRUE(net.ok());
  auto error = [&](const MvsWindow& w) {
    auto out = (*net)->Predict(w);
    EXPECT_FALSE(out.ok());
    EXPECT_EQ(out.status().code(), StatusCode::kInvalidArgument);
    return out.status().message();
  };
  const MvsWindow good = RandomWindow(3, 64, 32, 4);
  MvsWindow w = good;
  w.images.pop_back();
  w.T_world_cam.pop_back();
  EXPECT_NE(error(w).find("num_views"), std::string::npos);
  w = RandomWindow(1, 64, 32, 4);
  EXPECT_NE(error(w).find("at least 2"), std::string::npos);
  w = good;
  w.images.pop_back();
  EXPECT_NE(error(w).find("images"), std::string::npos);
  w = RandomWindow(3, 48, 32, 4);
  EXPECT_NE(error(w).find("divisible by 32"), std::string::npos);
  w = good;
  w.images[1] = ImageRgb(32, 32);
  EXPECT_NE(error(w).find("image 1"), std::string::npos);
  w = good;
  w.T_world_cam[2].translation().x() = std::nan("");
  EXPECT_NE(error(w).find("T_world_cam[2]"), std::string::npos);
  w = good;
  w.depth_min_m = 6.0;
  EXPECT_NE(error(w).find("depth range"), std::string::npos);
  w = good;
  w.reference_index = 5;
  EXPECT_NE(error(w).find("reference_index"), std::string::npos);
  w = good;
  w.camera.fx = std::nan("");
  EXPECT_NE(error(w).find("fx"), std::string::npos);
  EXPECT_EQ((*net)->ComputeFeatures(ImageRgb(40, 32)).status().code(), StatusCode::kInvalidArgument);

  MvsOptions bad = SmallOptions();
  bad.planes_per_stage[2] = 3;
  EXPECT_EQ(CvaMvsNet::Create(bad).status().code(), StatusCode::kInvalidArgument);
  bad = SmallOptions();
  bad.device = "toaster";
  EXPECT_EQ(CvaMvsNet::Create(bad).status().code(), StatusCode::kInvalidArgument);
}

}  // namespace
}  // namespace tandem::mvs
