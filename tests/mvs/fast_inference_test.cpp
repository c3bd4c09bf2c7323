// The server's inference path: CUDA device, caller's stream, FP16,
// channels-last, cached features, memory counters. CUDA tests skip (saying
// so) without a CUDA LibTorch and GPU; FP16 accuracy is checked with the
// authors' weights where ../shared/data has them.
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <random>

#include <gtest/gtest.h>

#include "tandem/eval/depth_metrics.h"
#include "tandem/mvs/cva_mvsnet.h"
#include "tandem/mvs/mvs_device.h"
#include "tandem/mvs/training_data.h"
#include "test_utils.h"

namespace tandem::mvs {
namespace {

#define REQUIRE_CUDA()                                                                                    \
  if (CudaDeviceCount() == 0) {                                                                          \
    GTEST_SKIP() << "no CUDA device for this build (LibTorch " << TorchVersion()                         \
                 << (BuiltWithCuda() ? ", built with CUDA" : ", CPU-only") << ")";                        \
  }

MvsOptions SmallOptions(const std::string& device = "cpu") {
  MvsOptions o;
  o.planes_per_stage = {8, 4, 4};
  o.num_views = 3;
  o.device = device;
  return o;
}

TrainingWindow Rendered(int width, int height, int views, uint64_t seed) {
  TrainingDataOptions d;
  d.width = width;
  d.height = height;
  d.num_views = views;
  d.photometric_probability = 0.0;
  auto w = TrainingWindowSource(d, seed).Window(0);
  EXPECT_TRUE(w.ok()) << w.status().ToString();
  return std::move(*w);
}

struct Agreement {
  double max_rel = 0.0, median_rel = 0.0;  // |a - b| / depth range; NaN if any pixel is not finite
};
size_t NonFinite(const DepthMap& d) {
  return size_t(std::count_if(d.data(), d.data() + d.size(), [](float v) { return !std::isfinite(v); }));
}
Agreement Compare(const DepthMap& a, const DepthMap& b, double range) {
  if (NonFinite(a) + NonFinite(b) > 0) return {std::nan(""), std::nan("")};  // (sorting NaN is undefined)
  std::vector<double> d;
  for (size_t i = 0; i < a.size(); ++i) d.push_back(std::abs(double(a.data()[i]) - double(b.data()[i])) / range);
  std::sort(d.begin(), d.end());
  return {d.back(), d[d.size() / 2]};
}

TEST(MvsFastInferenceTest, Fp16NeedsCuda) {
  MvsOptions o = SmallOptions();
  o.precision = MvsPrecision::kFloat16;
  const Status s = o.Validate();
  EXPECT_EQ(s.code(), StatusCode::kInvalidArgument);
  EXPECT_NE(s.message().find("precision"), std::string::npos);
  EXPECT_STREQ(MvsPrecisionName(MvsPrecision::kFloat16), "fp16");
}

TEST(MvsFastInferenceTest, CpuIgnoresStreamsAndHasNoCudaCounters) {
  auto stream = PoolStream("cpu");
  ASSERT_TRUE(stream.ok());
  EXPECT_EQ(*stream, nullptr);
  EXPECT_TRUE(SynchronizeStream("cpu", nullptr).ok());
  EXPECT_EQ(MemoryStats("cpu").status().code(), StatusCode::kFailedPrecondition);
  EXPECT_EQ(*DeviceDescription("cpu"), "cpu");
  if (!BuiltWithCuda()) {
    EXPECT_EQ(PoolStream("cuda").status().code(), StatusCode::kFailedPrecondition);
  }
}

TEST(MvsFastInferenceTest, CudaMatchesCpuAndStreamsAgree) {
  REQUIRE_CUDA();
  auto cpu = CvaMvsNet::Create(SmallOptions());
  ASSERT_TRUE(cpu.ok());
  const MvsWeights weights = (*cpu)->weights();
  auto cpu_folded = CvaMvsNet::Create(SmallOptions(), weights);
  auto gpu = CvaMvsNet::Create(SmallOptions("cuda"), weights);
  ASSERT_TRUE(cpu_folded.ok() && gpu.ok()) << gpu.status().ToString();
  const TrainingWindow w = Rendered(128, 96, 3, 11);
  const double range = w.window.depth_max_m - w.window.depth_min_m;
  auto a = (*cpu_folded)->Predict(w.window);
  auto b = (*gpu)->Predict(w.window);
  ASSERT_TRUE(a.ok() && b.ok()) << b.status().ToString();
  EXPECT_LT(Compare(a->depth, b->depth, range).max_rel, 1e-3);

  // The caller's stream, cached features computed on it: the same depth.
  auto stream = PoolStream("cuda");
  ASSERT_TRUE(stream.ok()) << stream.status().ToString();
  ASSERT_NE(*stream, nullptr);
  std::vector<MvsFeatures> features;
  for (const ImageRgb& image : w.window.images) {
    auto f = (*gpu)->ComputeFeatures(image, *stream);
    ASSERT_TRUE(f.ok()) << f.status().ToString();
    features.push_back(*f);
  }
  MvsWindow geometry = w.window;
  geometry.images.clear();
  auto c = (*gpu)->PredictFromFeatures(geometry, features, *stream);
  ASSERT_TRUE(c.ok()) << c.status().ToString();
  EXPECT_LT(Compare(b->depth, c->depth, range).max_rel, 1e-5);
  EXPECT_TRUE(SynchronizeStream("cuda", *stream).ok());

  // Features of one device do not feed a network of another.
  EXPECT_EQ((*cpu_folded)->PredictFromFeatures(geometry, features).status().code(), StatusCode::kInvalidArgument);
}

TEST(MvsFastInferenceTest, MemoryCountersSeeAWindow) {
  REQUIRE_CUDA();
  auto gpu = CvaMvsNet::Create(SmallOptions("cuda"));
  ASSERT_TRUE(gpu.ok());
  const TrainingWindow w = Rendered(128, 96, 3, 12);
  auto reset = ResetPeakMemory("cuda");
  if (!reset.ok()) GTEST_SKIP() << reset.ToString();
  ASSERT_TRUE((*gpu)->Predict(w.window).ok());
  auto stats = MemoryStats("cuda");
  ASSERT_TRUE(stats.ok()) << stats.status().ToString();
  EXPECT_GT(stats->peak_allocated_bytes, 1 << 20);
  EXPECT_GE(stats->peak_reserved_bytes, stats->peak_allocated_bytes);
  std::printf("peak %.1f MiB allocated, %.1f MiB reserved\n", stats->peak_allocated_bytes / 1048576.0,
              stats->peak_reserved_bytes / 1048576.0);
}

// The counters in a process that has done no CUDA work yet, as the server
// asks for them before its first window: the allocator is not set up then,
// and the calls used to throw (tandem_bench_server died of it on the H100).
// The statement runs in a fresh process (the "threadsafe" death-test style
// starts the test binary again), where nothing has touched CUDA.
TEST(MvsFastInferenceTest, MemoryCountersBeforeAnyCudaWork) {
  REQUIRE_CUDA();
#ifndef TANDEM_TORCH_MEMORY_STATS
  GTEST_SKIP() << "this build has no CUDA caching allocator statistics (TANDEM_TORCH_MEMORY_STATS)";
#endif
  const std::string style = GTEST_FLAG_GET(death_test_style);
  GTEST_FLAG_SET(death_test_style, "threadsafe");
  EXPECT_EXIT(
      {
        const Status reset = ResetPeakMemory("cuda");
        const auto stats = MemoryStats("cuda");
        if (!reset.ok() || !stats.ok()) {
          std::fprintf(stderr, "%s / %s\n", reset.ToString().c_str(), stats.status().ToString().c_str());
        }
        std::_Exit(reset.ok() && stats.ok() ? 0 : 3);
      },
      ::testing::ExitedWithCode(0), "");
  GTEST_FLAG_SET(death_test_style, style.c_str());
}

// FP16 and channels-last against FP32 with the authors' weights on a
// rendered 7-view window: the depth agrees and a1 against the ground truth
// is the same.
TEST(MvsFastInferenceTest, HalfPrecisionLosesNothingMeasurable) {
  REQUIRE_CUDA();
  TANDEM_REQUIRE_SHARED(model, "reference_cva_mvsnet/tandem_cva_mvsnet_640x480_7views_cpu.pt");
  auto weights = ImportTorchScriptWeights(model);
  ASSERT_TRUE(weights.ok()) << weights.status().ToString();
  const TrainingWindow w = Rendered(320, 256, 7, 13);
  const double range = w.window.depth_max_m - w.window.depth_min_m;
  MvsOptions o;
  o.device = "cuda";
  auto fp32 = CvaMvsNet::Create(o, *weights);
  ASSERT_TRUE(fp32.ok());
  auto reference = (*fp32)->Predict(w.window);
  ASSERT_TRUE(reference.ok());
  EXPECT_EQ(NonFinite(reference->depth), 0u) << "fp32";
  auto a1_of = [&](const DepthMap& d) { return eval::ComputeDepthMetrics(w.depth, d)->a1; };
  const double a1_fp32 = a1_of(reference->depth);
  // fp16; fp16 with channels-last 3D volumes; and with a channels-last feature network too.
  for (int layout : {0, 1, 2}) {
    const bool channels_last = layout >= 1;
    o.precision = MvsPrecision::kFloat16;
    o.channels_last = channels_last;
    o.channels_last_features = layout == 2;
    auto fp16 = CvaMvsNet::Create(o, *weights);
    ASSERT_TRUE(fp16.ok()) << fp16.status().ToString();
    auto out = (*fp16)->Predict(w.window);
    ASSERT_TRUE(out.ok()) << out.status().ToString();
    // NaN or inf depth (it was: the stage-3 cost overflowed half precision)
    // would also drop out of a1, which skips pixels without a valid depth.
    const char* name = layout == 0 ? "" : layout == 1 ? " channels-last" : " channels-last + features";
    EXPECT_EQ(NonFinite(out->depth), 0u) << "fp16" << name;
    const Agreement g = Compare(reference->depth, out->depth, range);
    const double a1 = a1_of(out->depth);
    std::printf("fp16%s vs fp32: max |diff| %.2e, median %.2e of the range; a1 %.2f %% vs %.2f %%; CUDA graphs %s\n",
                name, g.max_rel, g.median_rel, 100 * a1, 100 * a1_fp32,
                (*fp16)->CudaGraphState().c_str());
    EXPECT_LT(g.median_rel, 1e-3);
    EXPECT_NEAR(a1, a1_fp32, 0.01);
  }
  o.precision = MvsPrecision::kFloat32;
  o.channels_last = true;
  o.channels_last_features = false;
  auto cl32 = CvaMvsNet::Create(o, *weights);
  ASSERT_TRUE(cl32.ok());
  auto out = (*cl32)->Predict(w.window);
  ASSERT_TRUE(out.ok());
  EXPECT_LT(Compare(reference->depth, out->depth, range).max_rel, 1e-3);
}

// CUDA graphs (the default) against eager calls of the same network: every
// entry point, windows of one size in turn (the graph's inputs are really
// refilled) and a second size (a second graph).
TEST(MvsFastInferenceTest, CudaGraphsGiveTheEagerDepth) {
  REQUIRE_CUDA();
  auto first = CvaMvsNet::Create(SmallOptions("cuda"));
  ASSERT_TRUE(first.ok()) << first.status().ToString();
  const MvsWeights weights = (*first)->weights();
  for (MvsPrecision precision : {MvsPrecision::kFloat32, MvsPrecision::kFloat16}) {
    MvsOptions o = SmallOptions("cuda");
    o.precision = precision;
    o.channels_last = precision == MvsPrecision::kFloat16;
    o.cuda_graphs = false;
    auto eager = CvaMvsNet::Create(o, weights);
    o.cuda_graphs = true;
    auto graphs = CvaMvsNet::Create(o, weights);
    ASSERT_TRUE(eager.ok() && graphs.ok());
    EXPECT_EQ((*eager)->CudaGraphState(), "off (options)");
    // The same kernels run eagerly and replayed; the bound is the one of
    // CUDA vs CPU above (cuDNN's benchmark may time another algorithm best).
    const double tolerance = 1e-3;
    double worst = 0.0;
    const std::vector<TrainingWindow> windows = {Rendered(128, 96, 3, 21), Rendered(128, 96, 3, 22),
                                                 Rendered(128, 96, 3, 21), Rendered(160, 128, 3, 23),
                                                 Rendered(128, 96, 3, 22)};
    std::vector<DepthMap> from_graphs;
    for (const TrainingWindow& w : windows) {
      const double range = w.window.depth_max_m - w.window.depth_min_m;
      auto a = (*eager)->Predict(w.window);
      auto b = (*graphs)->Predict(w.window);
      ASSERT_TRUE(a.ok() && b.ok()) << b.status().ToString();
      EXPECT_EQ(NonFinite(b->depth), 0u);
      const double diff = Compare(a->depth, b->depth, range).max_rel;
      EXPECT_LT(diff, tolerance) << MvsPrecisionName(precision);
      worst = std::max(worst, diff);
      // Cached features, through the feature graph and the window graph.
      std::vector<MvsFeatures> features;
      for (const ImageRgb& image : w.window.images) {
        auto f = (*graphs)->ComputeFeatures(image);
        ASSERT_TRUE(f.ok()) << f.status().ToString();
        features.push_back(*f);
      }
      MvsWindow geometry = w.window;
      geometry.images.clear();
      auto c = (*graphs)->PredictFromFeatures(geometry, features);
      ASSERT_TRUE(c.ok()) << c.status().ToString();
      const double cached_diff = Compare(a->depth, c->depth, range).max_rel;
      EXPECT_LT(cached_diff, tolerance) << MvsPrecisionName(precision);
      worst = std::max(worst, cached_diff);
      from_graphs.push_back(b->depth);
    }
    // Different windows give different depth maps (not a stale output).
    EXPECT_GT(Compare(from_graphs[0], from_graphs[1], 1.0).median_rel, 1e-5);
#ifdef TANDEM_TORCH_CUDA_GRAPHS
    EXPECT_EQ((*graphs)->CudaGraphState(), "on");
#endif
    std::printf("%s: CUDA graphs %s; graphs vs eager: max |diff| %.2e of the range\n", MvsPrecisionName(precision),
                (*graphs)->CudaGraphState().c_str(), worst);
  }
}

}  // namespace
}  // namespace tandem::mvs
