// tandem_bench_mvs: time and memory per CVA-MVSNet window as the server runs
// it, FP32 and FP16 (NCDHW and channels-last), with and without cached
// features, next to the authors' TorchScript module on the same device in
// the same run; then the depth agreement of the variants and their accuracy
// against the ground truth of rendered windows.
//
//   tandem_bench_mvs [--device cuda|cpu] [--width W] [--height H] [--views V]
//       [--windows N] [--warmup K] [--reference FILE.pt] [--weights FILE.safetensors]
//       [--scenes N] [--seed S] [--no-fp16] [--no-channels-last] [--no-eager] [--no-profile]
//
// Every variant replays CUDA graphs (MvsOptions::cuda_graphs) where this
// LibTorch has them; on CUDA one more row, "-eager", runs the fastest
// variant without graphs (--no-eager drops it). With graphs the graph's
// working memory is allocated at capture (a warm-up window), so it counts as
// held before the timed windows and "window MiB" shows only the rest.
// Last (CUDA, unless --no-profile), the GPU time of one eager fp16-cl window
// split by the network's parts (CvaMvsNet::ProfileWindow):
// its sum next to the window's wall time says whether the host or the GPU
// bounds it.
//
// Defaults: CUDA at 640x480 (20 windows after 5 warm-up) when a GPU is
// visible, else the CPU at 320x256 (3 after 1; 240 is not divisible by 32). Weights: --weights, else
// those imported from --reference, else random (then accuracy is
// meaningless and says so). Times are wall-clock from a synchronised stream
// to the returned host depth map (the call's one wait), median and 90th
// percentile; memory is the peak of LibTorch's CUDA caching allocator during
// the timed windows (cached features included).
#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <functional>
#include <iostream>
#include <map>
#include <optional>
#include <string>
#include <vector>

#include "tandem/common/crash_report.h"
#include "tandem/eval/depth_metrics.h"
#include "tandem/mvs/cva_mvsnet.h"
#include "tandem/mvs/mvs_device.h"
#include "tandem/mvs/torchscript_mvsnet.h"
#include "tandem/mvs/training_data.h"
#include "tandem/mvs/weight_file.h"

namespace {

using namespace tandem;
using Clock = std::chrono::steady_clock;

int Fail(const Status& s) {
  std::cerr << "tandem_bench_mvs: " << s.ToString() << "\n";
  return 1;
}

struct Timing {
  double median_ms = 0, p90_ms = 0;
  double peak_mib = -1;     // < 0: not measured
  double working_mib = -1;  // peak less what was held before the timed windows (weights, cached features)
};

struct Variant {
  std::string name;
  mvs::MvsPrecision precision;
  bool channels_last;
  bool cuda_graphs = true;
  bool channels_last_features = false;
  bool fused_conv_relu = false;
};

double Percentile(std::vector<double> v, double q) {
  std::sort(v.begin(), v.end());
  return v[std::min(v.size() - 1, size_t(q * double(v.size() - 1) + 0.5))];
}

int Run(int argc, char** argv) {
  std::string device = mvs::CudaDeviceCount() > 0 ? "cuda" : "cpu";
  int width = 0, height = 0, views = 7, windows = -1, warmup = -1, scenes = 4;
  uint64_t seed = 424242;
  std::string reference_path, weights_path;
  bool fp16 = true, channels_last = true, graphs_variant = true, profile = true;
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    auto value = [&]() -> std::string {
      if (i + 1 >= argc) {
        std::cerr << "tandem_bench_mvs: " << a << " needs a value\n";
        std::exit(2);
      }
      return argv[++i];
    };
    auto integer = [&]() {
      const std::string v = value();
      char* end = nullptr;
      const long x = std::strtol(v.c_str(), &end, 10);
      if (v.empty() || *end || x < 0) {
        std::cerr << "tandem_bench_mvs: " << a << " needs a non-negative integer\n";
        std::exit(2);
      }
      return int(x);
    };
    if (a == "--device") device = value();
    else if (a == "--width") width = integer();
    else if (a == "--height") height = integer();
    else if (a == "--views") views = integer();
    else if (a == "--windows") windows = integer();
    else if (a == "--warmup") warmup = integer();
    else if (a == "--scenes") scenes = std::max(1, integer());
    else if (a == "--seed") seed = uint64_t(integer());
    else if (a == "--reference") reference_path = value();
    else if (a == "--weights") weights_path = value();
    else if (a == "--no-fp16") fp16 = false;
    else if (a == "--no-channels-last") channels_last = false;
    else if (a == "--no-eager") graphs_variant = false;
    else if (a == "--no-profile") profile = false;
    else {
      std::cerr << "tandem_bench_mvs: unknown argument '" << a << "' (see the header of apps/bench_mvs.cpp)\n";
      return 2;
    }
  }
  auto description = mvs::DeviceDescription(device);
  if (!description.ok()) return Fail(description.status());
  const bool cuda = device.rfind("cuda", 0) == 0;
  if (width == 0) width = cuda ? 640 : 320;
  // 320x240 is not divisible by 32 (the 3D U-Net at stage 1); 320x256 is the nearest size that is.
  if (height == 0) height = cuda ? 480 : 256;
  if (windows < 0) windows = cuda ? 20 : 3;
  if (warmup < 0) warmup = cuda ? 5 : 1;
  windows = std::max(windows, 1);
  if (!cuda) fp16 = channels_last = false;  // CUDA-only variants

  // Rendered windows with ground truth.
  mvs::TrainingDataOptions data;
  data.width = width;
  data.height = height;
  data.num_views = views;
  data.windows_per_scene = 1;
  data.photometric_probability = 0.5;
  if (Status s = data.Validate(); !s.ok()) return Fail(s);
  mvs::TrainingWindowSource source(data, seed);
  std::vector<mvs::TrainingWindow> rendered;
  for (int i = 0; i < scenes; ++i) {
    auto w = source.Window(uint64_t(i));
    if (!w.ok()) return Fail(w.status());
    rendered.push_back(std::move(*w));
  }

  mvs::MvsOptions options;
  options.num_views = views;
  options.device = device;
  std::string weights_source = "random (accuracy not meaningful)";
  std::optional<mvs::MvsWeights> weights;
  if (!weights_path.empty()) {
    auto file = mvs::LoadWeightFile(weights_path);
    if (!file.ok()) return Fail(file.status());
    options.planes_per_stage = file->options.planes_per_stage;
    options.interval_ratios = file->options.interval_ratios;
    options.view_aggregation = file->options.view_aggregation;
    weights = file->weights;
    weights_source = weights_path;
  } else if (!reference_path.empty()) {
    auto imported = mvs::ImportTorchScriptWeights(reference_path, options);
    if (!imported.ok()) return Fail(imported.status());
    weights = *imported;
    weights_source = "imported from " + reference_path;
  }
  std::printf("tandem_bench_mvs: %s (%s), LibTorch %s; %dx%d, %d views, planes %d/%d/%d; weights %s; "
              "%d timed windows after %d warm-up, %d rendered scenes\n",
              device.c_str(), description->c_str(), mvs::TorchVersion().c_str(), width, height, views,
              options.planes_per_stage[0], options.planes_per_stage[1], options.planes_per_stage[2],
              weights_source.c_str(), windows, warmup, scenes);
  std::fflush(stdout);

  mvs::CudaStream stream = nullptr;
  if (cuda) {
    auto s = mvs::PoolStream(device);
    if (!s.ok()) return Fail(s.status());
    stream = *s;
  }
  // Times `call(window index)` over warm-up + timed windows.
  auto measure = [&](const std::function<Status(int)>& call) -> StatusOr<Timing> {
    for (int i = 0; i < warmup; ++i) TANDEM_RETURN_IF_ERROR(call(i));
    double held_mib = -1;
    if (cuda) {
      TANDEM_RETURN_IF_ERROR(mvs::SynchronizeStream(device, stream));
      (void)mvs::ResetPeakMemory(device);
      if (auto m = mvs::MemoryStats(device); m.ok()) held_mib = double(m->allocated_bytes) / 1048576.0;
    }
    std::vector<double> ms;
    for (int i = 0; i < windows; ++i) {
      if (cuda) TANDEM_RETURN_IF_ERROR(mvs::SynchronizeStream(device, stream));
      const auto t0 = Clock::now();
      TANDEM_RETURN_IF_ERROR(call(warmup + i));
      if (cuda) TANDEM_RETURN_IF_ERROR(mvs::SynchronizeStream(device, stream));
      ms.push_back(std::chrono::duration<double, std::milli>(Clock::now() - t0).count());
    }
    Timing t;
    t.median_ms = Percentile(ms, 0.5);
    t.p90_ms = Percentile(ms, 0.9);
    if (cuda) {
      auto m = mvs::MemoryStats(device);
      if (m.ok() && held_mib >= 0) {
        t.peak_mib = double(m->peak_allocated_bytes) / 1048576.0;
        t.working_mib = t.peak_mib - held_mib;
      }
    }
    return t;
  };

  std::vector<Variant> variants = {{"fp32", mvs::MvsPrecision::kFloat32, false}};
  if (channels_last) variants.push_back({"fp32-cl", mvs::MvsPrecision::kFloat32, true});
  if (fp16) variants.push_back({"fp16", mvs::MvsPrecision::kFloat16, false});
  if (fp16 && channels_last) variants.push_back({"fp16-cl", mvs::MvsPrecision::kFloat16, true});
  // The feature network channels-last too (MvsOptions::channels_last_features).
  if (fp16 && channels_last) variants.push_back({"fp16-clf", mvs::MvsPrecision::kFloat16, true, true, true});
  // Convolution + bias + ReLU as one cuDNN call (MvsOptions::fused_conv_relu).
  if (cuda) variants.push_back({"fp32-fused", mvs::MvsPrecision::kFloat32, false, true, false, true});
  if (cuda && fp16 && channels_last) {
    variants.push_back({"fp16-clf-fused", mvs::MvsPrecision::kFloat16, true, true, true, true});
  }
  // The fastest variant without CUDA graphs: what the graphs gain.
  if (cuda && graphs_variant) {
    variants.push_back({fp16 && channels_last ? "fp16-cl-eager" : "fp32-eager",
                        fp16 ? mvs::MvsPrecision::kFloat16 : mvs::MvsPrecision::kFloat32, fp16 && channels_last, false});
  }

  struct Row {
    std::string engine, variant, features;
    Timing t;
  };
  std::vector<Row> rows;
  std::vector<std::pair<std::string, std::vector<DepthMap>>> depths;  // per variant, per rendered window
  for (const Variant& v : variants) {
    mvs::MvsOptions o = options;
    o.precision = v.precision;
    o.channels_last = v.channels_last;
    o.channels_last_features = v.channels_last_features;
    o.cuda_graphs = v.cuda_graphs;
    o.fused_conv_relu = v.fused_conv_relu;
    auto created = weights ? mvs::CvaMvsNet::Create(o, *weights) : mvs::CvaMvsNet::Create(o);
    if (!created.ok()) return Fail(created.status());
    mvs::CvaMvsNet& net = **created;
    auto full = measure([&](int i) {
      return net.Predict(rendered[size_t(i) % rendered.size()].window, stream).status();
    });
    if (!full.ok()) return Fail(full.status());
    rows.push_back({"project", v.name, "computed (all views)", *full});

    // Features of every keyframe of every window, computed once.
    std::vector<std::vector<mvs::MvsFeatures>> cached(rendered.size());
    std::vector<mvs::MvsWindow> geometry(rendered.size());
    for (size_t w = 0; w < rendered.size(); ++w) {
      for (const ImageRgb& image : rendered[w].window.images) {
        auto f = net.ComputeFeatures(image, stream);
        if (!f.ok()) return Fail(f.status());
        cached[w].push_back(*f);
      }
      geometry[w] = rendered[w].window;
      geometry[w].images.clear();
    }
    // The server's case: the newest keyframe is new, the others cached.
    auto one_new = measure([&](int i) -> Status {
      const size_t w = size_t(i) % rendered.size();
      std::vector<mvs::MvsFeatures> features = cached[w];
      auto f = net.ComputeFeatures(rendered[w].window.images.back(), stream);
      if (!f.ok()) return f.status();
      features.back() = *f;
      return net.PredictFromFeatures(geometry[w], features, stream).status();
    });
    if (!one_new.ok()) return Fail(one_new.status());
    rows.push_back({"project", v.name, "cached + 1 new", *one_new});
    auto all_cached = measure([&](int i) {
      const size_t w = size_t(i) % rendered.size();
      return net.PredictFromFeatures(geometry[w], cached[w], stream).status();
    });
    if (!all_cached.ok()) return Fail(all_cached.status());
    rows.push_back({"project", v.name, "all cached", *all_cached});

    std::vector<DepthMap> d;
    for (const mvs::TrainingWindow& w : rendered) {
      auto out = net.Predict(w.window, stream);
      if (!out.ok()) return Fail(out.status());
      d.push_back(std::move(out->depth));
    }
    depths.emplace_back("project " + v.name, std::move(d));
    std::printf("  measured project %s (CUDA graphs %s)\n", v.name.c_str(), net.CudaGraphState().c_str());
    std::fflush(stdout);
  }

  std::optional<Timing> reference_timing;
  if (!reference_path.empty()) {
    mvs::MvsOptions o = options;
    auto reference = mvs::TorchScriptMvsNet::Load(reference_path, o);
    if (!reference.ok()) {
      std::printf("reference module not run: %s\n", reference.status().ToString().c_str());
    } else {
      // The module runs on the device's current stream.
      auto t = measure([&](int i) { return (*reference)->Predict(rendered[size_t(i) % rendered.size()].window).status(); });
      if (!t.ok()) return Fail(t.status());
      reference_timing = *t;
      rows.push_back({"reference", "TorchScript", "computed (all views)", *t});
      std::vector<DepthMap> d;
      for (const mvs::TrainingWindow& w : rendered) {
        auto out = (*reference)->Predict(w.window);
        if (!out.ok()) return Fail(out.status());
        d.push_back(std::move(out->depth));
      }
      depths.emplace_back("reference", std::move(d));
    }
  }

  std::printf("\n%-10s %-12s %-22s %10s %10s %10s %12s %13s\n", "engine", "variant", "features", "median ms",
              "p90 ms", "peak MiB", "window MiB", "vs reference");
  for (const Row& r : rows) {
    char peak[32] = "n/a", working[32] = "n/a", ratio[32] = "";
    if (r.t.peak_mib >= 0) std::snprintf(peak, sizeof(peak), "%.0f", r.t.peak_mib);
    if (r.t.working_mib >= 0) std::snprintf(working, sizeof(working), "%.0f", r.t.working_mib);
    if (reference_timing) std::snprintf(ratio, sizeof(ratio), "%.2fx", r.t.median_ms / reference_timing->median_ms);
    std::printf("%-10s %-12s %-22s %10.2f %10.2f %10s %12s %13s\n", r.engine.c_str(), r.variant.c_str(),
                r.features.c_str(), r.t.median_ms, r.t.p90_ms, peak, working, ratio);
  }
  std::printf("(peak: most held by tensors during the timed windows, cached features of all %zu windows included; "
              "window: peak less what was held before them)\n",
              rendered.size());

  // Agreement with project fp32 and accuracy against the ground truth.
  std::printf("\naccuracy on %zu rendered windows (mean over windows); agreement with project fp32 over all pixels\n",
              rendered.size());
  std::printf("%-22s %8s %8s %18s %20s %11s\n", "variant", "abs cm", "a1 %", "max |diff|/range",
              "median |diff|/range", "non-finite");
  const std::vector<DepthMap>& base = depths.front().second;
  for (const auto& [name, maps] : depths) {
    eval::DepthMetricsAccumulator acc;
    std::vector<double> rel;
    size_t non_finite = 0;
    for (size_t w = 0; w < maps.size(); ++w) {
      auto m = eval::ComputeDepthMetrics(rendered[w].depth, maps[w]);
      if (m.ok()) acc.Add(*m);
      const double range = rendered[w].window.depth_max_m - rendered[w].window.depth_min_m;
      for (size_t i = 0; i < maps[w].size(); ++i) {
        const double d = std::abs(double(maps[w].data()[i]) - double(base[w].data()[i])) / range;
        // NaN / inf pixels are counted (they must not exist), not sorted.
        if (std::isfinite(d)) rel.push_back(d);
        else ++non_finite;
      }
    }
    const eval::DepthMetrics mean = acc.MeanOverImages();
    std::printf("%-22s %8.2f %8.2f %18.2e %20.2e %11zu\n", name.c_str(), mean.abs_cm(), 100.0 * mean.a1,
                rel.empty() ? 0.0 : Percentile(rel, 1.0), rel.empty() ? 0.0 : Percentile(rel, 0.5), non_finite);
  }
  // Where the GPU time of one eager window goes (CUDA events between the
  // network's parts), for fp16-cl (else the first variant).
  if (cuda && profile) {
    auto it = std::find_if(variants.begin(), variants.end(), [](const Variant& x) { return x.name == "fp16-cl"; });
    const Variant& v = it != variants.end() ? *it : variants.front();
    mvs::MvsOptions o = options;
    o.precision = v.precision;
    o.channels_last = v.channels_last;
    o.channels_last_features = v.channels_last_features;
    auto created = weights ? mvs::CvaMvsNet::Create(o, *weights) : mvs::CvaMvsNet::Create(o);
    if (!created.ok()) return Fail(created.status());
    StatusOr<std::vector<std::pair<std::string, double>>> parts = std::vector<std::pair<std::string, double>>{};
    for (int i = 0; i < 3 && parts.ok(); ++i) parts = (*created)->ProfileWindow(rendered[0].window, stream);  // last one counts
    if (!parts.ok()) {
      std::printf("\nprofile not measured: %s\n", parts.status().ToString().c_str());
    } else {
      double total = 0.0;
      std::map<std::string, double> groups;
      for (const auto& [name, ms] : *parts) {
        total += ms;
        groups[name.substr(0, name.find('.'))] += ms;
      }
      std::printf("\nGPU time of one eager %s window (CUDA events): %.2f ms in all; by part:", v.name.c_str(), total);
      for (const auto& [group, ms] : groups) std::printf(" %s %.2f", group.c_str(), ms);
      std::vector<std::pair<std::string, double>> sorted = *parts;
      std::sort(sorted.begin(), sorted.end(), [](const auto& a, const auto& b) { return a.second > b.second; });
      std::printf("\nlargest:");
      for (size_t i = 0; i < std::min<size_t>(14, sorted.size()); ++i) {
        std::printf("%s %s %.3f", i % 4 == 0 ? "\n " : ";", sorted[i].first.c_str(), sorted[i].second);
      }
      std::printf("\n");
    }
  }

  if (reference_timing) {
    double best_full = 1e30, best_cached = 1e30;
    for (const Row& r : rows) {
      if (r.engine != "project") continue;
      if (r.features == "computed (all views)") best_full = std::min(best_full, r.t.median_ms);
      if (r.features == "cached + 1 new") best_cached = std::min(best_cached, r.t.median_ms);
    }
    std::printf("\ntargets: best full window %.2f ms = %.2fx the reference's %.2f ms (target <= 0.25x: %s); "
                "best cached + 1 new %.2f ms (target < 10 ms: %s)\n",
                best_full, best_full / reference_timing->median_ms, reference_timing->median_ms,
                best_full <= 0.25 * reference_timing->median_ms ? "met" : "missed", best_cached,
                best_cached < 10.0 ? "met" : "missed");
  }
  return 0;
}

}  // namespace

int main(int argc, char** argv) {
  tandem::InstallCrashReport("tandem_bench_mvs");
  return Run(argc, argv);
}
