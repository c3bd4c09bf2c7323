// The FP16 path's values fit half precision, checked on the CPU in float32:
// the network prepared as the FP16 path prepares it (features scaled by
// kHalfPrecisionFeatureScale, internal/network.h) gives the same depth as
// the plain network, finite at every pixel, and every tensor the FP16 path
// stores in half precision (feature layers, squared differences, weighted
// and summed costs, 3D U-Net layers, logits) stays below 65504 / 8. Without
// the scaling the stage-3 cost sum reaches 1.9e5 with the authors' weights:
// inf in half precision and NaN depth on the GPU (found by
// MvsFastInferenceTest.HalfPrecisionLosesNothingMeasurable).
#include <cmath>
#include <cstdio>
#include <map>
#include <string>

#include <gtest/gtest.h>

#include "tandem/mvs/internal/network.h"
#include "tandem/mvs/training_data.h"
#include "tandem/mvs/weight_file.h"
#include "test_utils.h"

namespace tandem::mvs {
namespace {

constexpr double kHalfMax = 65504.0;
constexpr double kMargin = 8.0;
// The project's committed weight files.
const char* const kProjectWeights[] = {"server/mvs/weights/cva_mvsnet_gpu640x480_seed1_step3000.safetensors",
                                       "server/mvs/weights/cva_mvsnet_cpu160x128_seed1_step1274.safetensors"};

struct Range {
  double max_abs = 0.0;
  int64_t non_finite = 0;
};

TrainingWindow Rendered(uint64_t seed, double photometric) {
  TrainingDataOptions d;
  d.width = 320;
  d.height = 256;
  d.num_views = 7;
  d.photometric_probability = photometric;
  auto w = TrainingWindowSource(d, seed).Window(0);
  EXPECT_TRUE(w.ok()) << w.status().ToString();
  return std::move(*w);
}

// Runs the float32 CPU module on the window; `ranges` (may be null) gets the
// largest magnitude and the non-finite count of every observed tensor.
torch::Tensor Depth(internal::CvaMvsNetModule& module, const MvsWindow& window, std::map<std::string, Range>* ranges) {
  torch::NoGradGuard no_grad;
  std::vector<const ImageRgb*> images;
  std::vector<SE3> poses;
  for (int v : internal::ViewOrder(window)) {
    images.push_back(&window.images[size_t(v)]);
    poses.push_back(window.T_world_cam[size_t(v)]);
  }
  internal::TensorObserver observer = [ranges](const std::string& name, const torch::Tensor& t) {
    Range& r = (*ranges)[name];
    r.max_abs = std::max(r.max_abs, t.abs().max().item<double>());
    r.non_finite += (~torch::isfinite(t)).sum().item<int64_t>();
  };
  const internal::TensorObserver* obs = ranges ? &observer : nullptr;
  const auto views = module->feature(internal::ImagesToTensor(images), obs);
  const auto geometry =
      internal::UploadGeometry(window.camera, poses, window.depth_min_m, window.depth_max_m, torch::kCPU);
  return module->PredictDepth(views, geometry, obs)[kNumStages - 1].depth;
}

internal::CvaMvsNetModule Module(const MvsWeights& weights, bool scaled) {
  internal::CvaMvsNetModule m{MvsOptions{}};
  const Status s = internal::LoadWeights(m, weights.impl());
  EXPECT_TRUE(s.ok()) << s.ToString();
  m->FoldBatchNorm();
  m->eval();
  if (scaled) m->ScaleStageFeatures(internal::kHalfPrecisionFeatureScale);
  return m;
}

void ExpectHalfRange(const MvsWeights& weights, const char* what) {
  internal::CvaMvsNetModule plain = Module(weights, false), scaled = Module(weights, true);
  for (const auto& [seed, photometric] : {std::pair<uint64_t, double>{13, 0.0}, {14, 1.0}}) {
    const TrainingWindow w = Rendered(seed, photometric);
    const double range = w.window.depth_max_m - w.window.depth_min_m;
    std::map<std::string, Range> ranges, unscaled;
    const torch::Tensor a = Depth(plain, w.window, &unscaled);
    const torch::Tensor b = Depth(scaled, w.window, &ranges);
    EXPECT_EQ((~torch::isfinite(a)).sum().item<int64_t>(), 0) << what;
    EXPECT_EQ((~torch::isfinite(b)).sum().item<int64_t>(), 0) << what;
    // Powers of two: the scaled network computes the same numbers.
    const double diff = (a - b).abs().max().item<double>() / range;
    EXPECT_LT(diff, 1e-6) << what;
    std::string worst;
    double worst_value = 0.0;
    for (const auto& [name, r] : ranges) {
      EXPECT_EQ(r.non_finite, 0) << what << " " << name;
      EXPECT_LT(r.max_abs, kHalfMax / kMargin) << what << " seed " << seed << ": " << name << " reaches " << r.max_abs
                                               << " (unscaled " << unscaled[name].max_abs << ")";
      if (r.max_abs > worst_value) {
        worst_value = r.max_abs;
        worst = name;
      }
    }
    std::printf("[%s, seed %llu%s] largest stored value %.4g (%s; unscaled %.4g), stage-3 cost sum %.4g "
                "(unscaled %.4g); scaled vs plain depth %.2e of the range\n",
                what, (unsigned long long)seed, photometric > 0 ? ", photometric" : "", worst_value, worst.c_str(),
                unscaled[worst].max_abs, ranges["stage3.cost_sum"].max_abs, unscaled["stage3.cost_sum"].max_abs, diff);
  }
}

TEST(MvsHalfRangeTest, AuthorsWeightsFitHalfPrecision) {
  TANDEM_REQUIRE_SHARED(model, "reference_cva_mvsnet/tandem_cva_mvsnet_640x480_7views_cpu.pt");
  auto weights = ImportTorchScriptWeights(model);
  ASSERT_TRUE(weights.ok()) << weights.status().ToString();
  ExpectHalfRange(*weights, "authors' weights");
}

TEST(MvsHalfRangeTest, ProjectWeightsFitHalfPrecision) {
  for (const char* path : kProjectWeights) {
    auto file = LoadWeightFile(testing::SourceDir() + "/" + path);
    ASSERT_TRUE(file.ok()) << file.status().ToString();
    const std::string name = std::string(path).substr(std::string(path).find_last_of('/') + 1);
    ExpectHalfRange(file->weights, name.c_str());
  }
}

}  // namespace
}  // namespace tandem::mvs
