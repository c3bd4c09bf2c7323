// The project's CVA-MVSNet with the authors' weights (imported from their
// TorchScript export) must give the authors' module's depth, on random and on
// rendered windows: max |depth difference| <= 1e-3 of the depth range.
// Runs on the CPU at 160x128 (the CPU export takes ~1 min at 640x480), and
// on a GPU at 640x480 against the authors' CUDA export.
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <random>
#include <vector>

#include <gtest/gtest.h>

#include "tandem/mvs/cva_mvsnet.h"
#include "tandem/mvs/mvs_device.h"
#include "tandem/mvs/torchscript_mvsnet.h"
#include "tandem/render/renderer.h"
#include "tandem/render/scene.h"
#include "tandem/render/trajectory.h"
#include "test_utils.h"

namespace tandem::mvs {
namespace {

constexpr char kModel[] = "reference_cva_mvsnet/tandem_cva_mvsnet_640x480_7views_cpu.pt";
constexpr int kWidth = 160, kHeight = 128;

struct Comparison {
  double max_depth_diff = 0, max_conf_diff = 0;
  size_t pixels = 0;
};

Comparison Compare(const MvsOutput& a, const MvsOutput& b) {
  Comparison c;
  c.pixels = a.depth.size();
  for (size_t i = 0; i < a.depth.size(); ++i) {
    c.max_depth_diff = std::max(c.max_depth_diff, double(std::abs(a.depth.data()[i] - b.depth.data()[i])));
    c.max_conf_diff = std::max(c.max_conf_diff, double(std::abs(a.confidence.data()[i] - b.confidence.data()[i])));
  }
  return c;
}

// Runs both networks on the window and checks the depth difference.
void ExpectEqualToReference(const std::string& model, const MvsWindow& window, const MvsOptions& options,
                            const char* what) {
  auto weights = ImportTorchScriptWeights(model, options);
  ASSERT_TRUE(weights.ok()) << weights.status().ToString();
  auto net = CvaMvsNet::Create(options, *weights);
  ASSERT_TRUE(net.ok()) << net.status().ToString();
  auto reference = TorchScriptMvsNet::Load(model, options);
  ASSERT_TRUE(reference.ok()) << reference.status().ToString();
  auto ours = (*net)->Predict(window);
  ASSERT_TRUE(ours.ok()) << ours.status().ToString();
  auto theirs = (*reference)->Predict(window);
  ASSERT_TRUE(theirs.ok()) << theirs.status().ToString();
  ASSERT_EQ(ours->depth.width(), theirs->depth.width());
  ASSERT_EQ(ours->depth.height(), theirs->depth.height());
  const Comparison c = Compare(*ours, *theirs);
  const double range = window.depth_max_m - window.depth_min_m;
  {
    // Where the two differ: the share over the bound, the 99.9th
    // percentile, and the worst pixel's confidences (an ambiguous pixel has
    // a flat distribution over the planes).
    std::vector<double> diffs(ours->depth.size());
    size_t worst = 0, over = 0;
    for (size_t i = 0; i < diffs.size(); ++i) {
      diffs[i] = std::abs(double(ours->depth.data()[i]) - theirs->depth.data()[i]);
      if (diffs[i] > diffs[worst]) worst = i;
      over += diffs[i] > 1e-3 * range;
    }
    std::vector<double> sorted = diffs;
    const size_t k = std::min(sorted.size() - 1, size_t(0.999 * double(sorted.size())));
    std::nth_element(sorted.begin(), sorted.begin() + long(k), sorted.end());
    std::printf("[%s] pixels over 1e-3 of the range: %zu of %zu; 99.9th percentile %.3g of the range; worst pixel "
                "(%zu, %zu): depth %.4f vs %.4f m, confidence %.3f vs %.3f\n",
                what, over, diffs.size(), sorted[k] / range, worst % size_t(window.camera.width),
                worst / size_t(window.camera.width), ours->depth.data()[worst], theirs->depth.data()[worst],
                ours->confidence.data()[worst], theirs->confidence.data()[worst]);
  }
  std::printf("[%s] %dx%d, %zu px: max |depth difference| %.3g m = %.3g of the depth range; "
              "max |confidence difference| %.3g\n",
              what, window.camera.width, window.camera.height, c.pixels, c.max_depth_diff, c.max_depth_diff / range,
              c.max_conf_diff);
  EXPECT_LE(c.max_depth_diff, 1e-3 * range) << what;
  // The depth is not trivially constant (a test that cannot fail is a defect).
  const auto [lo, hi] = std::minmax_element(theirs->depth.pixels().begin(), theirs->depth.pixels().end());
  EXPECT_GT(*hi - *lo, 0.05 * range) << what;
}

MvsWindow RandomWindow(uint32_t seed, int width = kWidth, int height = kHeight) {
  std::mt19937 rng(seed);
  std::uniform_int_distribution<int> byte(0, 255);
  std::uniform_real_distribution<double> u(-1.0, 1.0);
  MvsWindow w;
  const double f = 140.0 * width / kWidth;
  w.camera = PinholeCamera{f, f, 0.5 * width - 0.5, 0.5 * height - 0.5, width, height};
  w.depth_min_m = 0.5;
  w.depth_max_m = 6.0;
  for (int v = 0; v < 7; ++v) {
    ImageRgb img(width, height);
    for (Rgb8& p : img.pixels()) p = Rgb8{uint8_t(byte(rng)), uint8_t(byte(rng)), uint8_t(byte(rng))};
    w.images.push_back(std::move(img));
    Vec6 xi;
    xi << 0.3 * u(rng), 0.2 * u(rng), 0.2 * u(rng), 0.1 * u(rng), 0.1 * u(rng), 0.1 * u(rng);
    w.T_world_cam.push_back(SE3::Exp(xi));
  }
  return w;
}

MvsWindow RenderedWindow(uint64_t seed, int width = kWidth, int height = kHeight) {
  MvsWindow w;
  auto scene = render::GenerateScene({}, seed);
  EXPECT_TRUE(scene.ok()) << scene.status().ToString();
  render::TrajectoryOptions topt;
  topt.num_frames = 61;
  auto poses = render::GenerateTrajectory(*scene, topt, seed);
  EXPECT_TRUE(poses.ok()) << poses.status().ToString();
  w.camera = render::DefaultCamera().Resized(width, height);
  render::Renderer renderer(*scene, w.camera);
  for (int v = 0; v < 7; ++v) {
    const SE3& T = (*poses)[size_t(10 * v)];
    w.images.push_back(renderer.Render(T).rgb);
    w.T_world_cam.push_back(T);
  }
  w.depth_min_m = 0.2;
  w.depth_max_m = 8.0;
  return w;
}

TEST(MvsReferenceTest, ImporterMapsEveryConstant) {
  TANDEM_REQUIRE_SHARED(model, kModel);
  auto weights = ImportTorchScriptWeights(model);
  ASSERT_TRUE(weights.ok()) << weights.status().ToString();
  // 13 feature layers and per stage 2 aggregation + 11 regularisation
  // layers: 52, each a weight and a (folded) bias except the 3 feature
  // output layers and the 3 probability layers, which have no bias.
  EXPECT_EQ(weights->num_tensors(), 2u * 52 - 6);
  auto net = CvaMvsNet::Create({}, *weights);
  ASSERT_TRUE(net.ok()) << net.status().ToString();
  EXPECT_EQ((*net)->weights().num_values(), weights->num_values());
  std::printf("imported %zu tensors, %zu values\n", weights->num_tensors(), weights->num_values());
}

TEST(MvsReferenceTest, ImporterErrorsNameTheMismatch) {
  TANDEM_REQUIRE_SHARED(model, kModel);
  MvsOptions o;
  o.planes_per_stage = {48, 8, 4};  // stage 2 was trained with 4 planes
  auto w = ImportTorchScriptWeights(model, o);
  ASSERT_FALSE(w.ok());
  EXPECT_EQ(w.status().code(), StatusCode::kInvalidArgument);
  EXPECT_NE(w.status().message().find("stage2.regularization"), std::string::npos) << w.status().message();
  o = {};
  o.view_aggregation = false;
  w = ImportTorchScriptWeights(model, o);
  ASSERT_FALSE(w.ok());
  EXPECT_NE(w.status().message().find("view aggregation off"), std::string::npos) << w.status().message();

  EXPECT_EQ(ImportTorchScriptWeights("/nonexistent/model.pt").status().code(), StatusCode::kNotFound);
  const std::string junk = testing::MakeTempDir("mvs-import") + "/junk.pt";
  std::ofstream(junk) << "not a zip archive";
  EXPECT_EQ(ImportTorchScriptWeights(junk).status().code(), StatusCode::kDataLoss);
}

TEST(MvsReferenceTest, MatchesTheAuthorsModuleOnRandomInputs) {
  TANDEM_REQUIRE_SHARED(model, kModel);
  ExpectEqualToReference(model, RandomWindow(7), MvsOptions{}, "random");
}

TEST(MvsReferenceTest, MatchesTheAuthorsModuleOnARenderedWindow) {
  TANDEM_REQUIRE_SHARED(model, kModel);
  ExpectEqualToReference(model, RenderedWindow(3), MvsOptions{}, "rendered");
}

// Pixels over 1e-3 of the depth range and the largest difference, as a
// share of the range.
struct Spread {
  size_t over = 0;
  double max = 0;
};

Spread SpreadOf(const MvsOutput& a, const MvsOutput& b, double range) {
  Spread s;
  for (size_t i = 0; i < a.depth.size(); ++i) {
    const double d = std::abs(double(a.depth.data()[i]) - b.depth.data()[i]) / range;
    s.over += d > 1e-3;
    s.max = std::max(s.max, d);
  }
  return s;
}

StatusOr<MvsOutput> RunTheirs(const std::string& model, const MvsOptions& options, const MvsWindow& window) {
  TANDEM_ASSIGN_OR_RETURN(auto reference, TorchScriptMvsNet::Load(model, options));
  return reference->Predict(window);
}

// The GPU check: the authors' CUDA export (batch norm folded into
// cuDNN convolution+ReLU) against the project's network with the imported
// weights, both FP32 on the GPU at the export's 640x480, TF32 and the cuDNN
// benchmark off (with TF32, LibTorch's default, each convolution keeps 10
// mantissa bits: the authors' module alone then moves by up to 3.3e-2 of
// the range on the random window).
//
// The rendered window must agree within 1e-3 of the range at every pixel.
// The random window (images of noise, random poses) cannot be held to that
// at 640x480 by any reimplementation: the authors' module itself is not
// reproducible there to 1e-3. Measured (H100, 2026-12-13): their CPU export
// against their CUDA export on this window, 60816 of 307200 pixels over
// 1e-3, max 1.66e-2 of the range; their CPU export against itself with one
// camera moved by 1 um, 14258 pixels over, max 1.43e-2 (on the CPU at
// 160x128 that perturbation moves it by 3.9e-4 at most, which is why the CPU
// test can hold random windows to 1e-3). So on the random window ours must
// be at least as close to their CUDA module as their own CPU module is
// (measured: 60355 pixels over, max 1.66e-2), with 2 % margin on both; a
// wrong layer, weight or warp gives differences of the order of the range.
TEST(MvsReferenceTest, MatchesTheAuthorsCudaModuleAt640x480) {
  TANDEM_REQUIRE_SHARED(cuda_model, "reference_cva_mvsnet/tandem_cva_mvsnet_640x480_7views.pt");
  TANDEM_REQUIRE_SHARED(cpu_model, kModel);
  if (CudaDeviceCount() == 0) {
    GTEST_SKIP() << "no CUDA device for this build (LibTorch " << TorchVersion()
                 << (BuiltWithCuda() ? ", built with CUDA" : ", CPU-only") << ")";
  }
  MvsOptions options;
  options.device = "cuda";
  options.cudnn_benchmark = false;  // the same algorithm choice for both, run to run
  const bool tf32 = CudnnTf32Allowed();
  SetCudnnTf32Allowed(false);
  ExpectEqualToReference(cuda_model, RenderedWindow(3, 640, 480), options, "rendered, CUDA");

  const MvsWindow window = RandomWindow(7, 640, 480);
  const double range = window.depth_max_m - window.depth_min_m;
  auto weights = ImportTorchScriptWeights(cuda_model, options);
  ASSERT_TRUE(weights.ok()) << weights.status().ToString();
  auto net = CvaMvsNet::Create(options, *weights);
  ASSERT_TRUE(net.ok()) << net.status().ToString();
  auto ours = (*net)->Predict(window);
  auto theirs_cuda = RunTheirs(cuda_model, options, window);
  SetCudnnTf32Allowed(tf32);
  auto theirs_cpu = RunTheirs(cpu_model, MvsOptions{}, window);
  ASSERT_TRUE(ours.ok()) << ours.status().ToString();
  ASSERT_TRUE(theirs_cuda.ok()) << theirs_cuda.status().ToString();
  ASSERT_TRUE(theirs_cpu.ok()) << theirs_cpu.status().ToString();
  const Spread ours_vs_theirs = SpreadOf(*ours, *theirs_cuda, range);
  const Spread their_own = SpreadOf(*theirs_cpu, *theirs_cuda, range);
  std::printf("[random, CUDA, 640x480] against the authors' CUDA module: ours %zu px over 1e-3, max %.3g of the "
              "range; their CPU module %zu px over, max %.3g\n",
              ours_vs_theirs.over, ours_vs_theirs.max, their_own.over, their_own.max);
  EXPECT_LE(double(ours_vs_theirs.over), 1.02 * double(their_own.over));
  EXPECT_LE(ours_vs_theirs.max, 1.02 * their_own.max);
  // Not two constant maps (a check that cannot fail is a defect).
  const auto [lo, hi] = std::minmax_element(theirs_cuda->depth.pixels().begin(), theirs_cuda->depth.pixels().end());
  EXPECT_GT(*hi - *lo, 0.05 * range);
}

TEST(MvsReferenceTest, EdgeFilterMatchesTheAuthorsModule) {
  TANDEM_REQUIRE_SHARED(model, kModel);
  MvsOptions options;
  options.discard_percentage = 10.0;
  auto weights = ImportTorchScriptWeights(model, options);
  ASSERT_TRUE(weights.ok()) << weights.status().ToString();
  auto net = CvaMvsNet::Create(options, *weights);
  auto reference = TorchScriptMvsNet::Load(model, options);
  ASSERT_TRUE(net.ok() && reference.ok());
  const MvsWindow window = RenderedWindow(3);
  auto ours = (*net)->Predict(window);
  auto theirs = (*reference)->Predict(window);
  ASSERT_TRUE(ours.ok() && theirs.ok());
  // A pixel at the threshold may fall on either side; everything else agrees.
  size_t discarded = 0, disagree = 0;
  double max_diff = 0;
  for (size_t i = 0; i < ours->depth.size(); ++i) {
    const float a = ours->depth.data()[i], b = theirs->depth.data()[i];
    discarded += b == 0.0f;
    if ((a == 0.0f) != (b == 0.0f)) {
      ++disagree;
    } else {
      max_diff = std::max(max_diff, double(std::abs(a - b)));
    }
  }
  std::printf("[edge filter 10 %%] discarded %zu of %zu px, %zu disagree, max |depth difference| %.3g m\n", discarded,
              ours->depth.size(), disagree, max_diff);
  EXPECT_NEAR(double(discarded) / double(ours->depth.size()), 0.10, 0.01);
  EXPECT_LE(disagree, ours->depth.size() / 1000);
  EXPECT_LE(max_diff, 1e-3 * (window.depth_max_m - window.depth_min_m));
}

TEST(MvsReferenceTest, ImportsTheCudaExportToo) {
  TANDEM_REQUIRE_SHARED(cpu_model, kModel);
  TANDEM_REQUIRE_SHARED(cuda_model, "reference_cva_mvsnet/tandem_cva_mvsnet_640x480_7views.pt");
  auto a = ImportTorchScriptWeights(cpu_model);
  auto b = ImportTorchScriptWeights(cuda_model);
  ASSERT_TRUE(a.ok()) << a.status().ToString();
  if (!b.ok() && b.status().code() == StatusCode::kDataLoss) {
    GTEST_SKIP() << "this LibTorch cannot load the CUDA export: " << b.status().message();
  }
  ASSERT_TRUE(b.ok()) << b.status().ToString();
  EXPECT_EQ(a->names(), b->names());
  EXPECT_EQ(a->num_values(), b->num_values());
}

TEST(MvsReferenceTest, ReferenceModuleRejectsBadWindows) {
  TANDEM_REQUIRE_SHARED(model, kModel);
  auto reference = TorchScriptMvsNet::Load(model);
  ASSERT_TRUE(reference.ok()) << reference.status().ToString();
  MvsWindow w = RandomWindow(1);
  w.T_world_cam[0].translation().y() = std::nan("");
  EXPECT_EQ((*reference)->Predict(w).status().code(), StatusCode::kInvalidArgument);
}

}  // namespace
}  // namespace tandem::mvs
