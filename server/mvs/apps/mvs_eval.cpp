// tandem_mvs_eval: depth accuracy of CVA-MVSNet weights on held-out rendered
// windows (ground-truth poses), next to the authors' TorchScript module on
// the same windows.
//
//   tandem_mvs_eval [--weights FILE.safetensors]... [--reference FILE.pt]
//       [--device cpu|cuda[:N]] [--width W] [--height H] [--views V]
//       [--validation-seed S] [--windows N] [--fp16]
//
// The windows are those of the trainer's validation (tandem_mvs_train
// --validation-seed S): the data source of training with seed S, window
// i * windows_per_scene for i < N, so each comes from another room (the
// first 4 are exactly the trainer's 4 validation windows). Defaults: seed
// 1000001, 8 windows, 640x480 on CUDA or 160x128 on the CPU, 7 views.
// Each --weights file is a row (with --fp16 on CUDA also its FP16
// channels-last row); --reference adds the authors' module (its CUDA export
// on CUDA; on the CPU give the _cpu.pt file). Metrics (tandem::eval):
// mean over windows of Abs (cm), AbsRel, a1/a2/a3 (share of pixels with
// relative error < 10 / 1 / 0.1 %), d1 (max ratio < 1.25), over pixels with
// ground truth and a prediction; "px %" is the share of ground-truth pixels
// that got a finite, positive depth, "non-finite" counts NaN/inf pixels
// (must be 0).
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <iostream>
#include <memory>
#include <string>
#include <vector>

#include "tandem/eval/depth_metrics.h"
#include "tandem/mvs/cva_mvsnet.h"
#include "tandem/mvs/mvs_device.h"
#include "tandem/mvs/torchscript_mvsnet.h"
#include "tandem/mvs/training_data.h"
#include "tandem/mvs/weight_file.h"

namespace {

using namespace tandem;
using Clock = std::chrono::steady_clock;

void Usage() {
  std::cerr << "usage: tandem_mvs_eval [--weights FILE.safetensors]... [--reference FILE.pt]\n"
               "         [--device cpu|cuda[:N]] [--width W] [--height H] [--views V]\n"
               "         [--validation-seed S] [--windows N] [--fp16]\n"
               "Depth accuracy on held-out rendered windows (the trainer's validation source), one row per\n"
               "engine; at least one of --weights / --reference.\n";
}

int Fail(const std::string& what, const Status& s) {
  std::cerr << "tandem_mvs_eval: " << what << ": " << s.ToString() << "\n";
  return 1;
}

struct Row {
  std::string engine;
  eval::DepthMetricsAccumulator metrics;
  size_t predicted = 0, with_ground_truth = 0, non_finite = 0;
  double seconds = 0.0;
  int windows = 0;
};

// Scores one predicted depth map against the window's ground truth.
void Score(const mvs::TrainingWindow& w, const DepthMap& depth, Row* row) {
  for (size_t i = 0; i < depth.size(); ++i) {
    const float p = depth.data()[i];
    if (!std::isfinite(p)) ++row->non_finite;
    if (IsValidDepth(w.depth.data()[i])) {
      ++row->with_ground_truth;
      row->predicted += IsValidDepth(p);
    }
  }
  auto m = eval::ComputeDepthMetrics(w.depth, depth);
  if (m.ok()) row->metrics.Add(*m);
  ++row->windows;
}

int Run(int argc, char** argv) {
  std::vector<std::string> weight_paths;
  std::string reference_path, device = mvs::CudaDeviceCount() > 0 ? "cuda" : "cpu";
  int width = 0, height = 0, views = 7, windows = 8;
  uint64_t seed = 1000001;
  bool fp16 = false;
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    auto value = [&]() -> std::string {
      if (i + 1 >= argc) {
        std::cerr << "tandem_mvs_eval: " << a << " needs a value\n";
        std::exit(2);
      }
      return argv[++i];
    };
    auto integer = [&](long min) {
      const std::string v = value();
      char* end = nullptr;
      const long x = std::strtol(v.c_str(), &end, 10);
      if (v.empty() || *end || x < min) {
        std::cerr << "tandem_mvs_eval: " << a << " needs an integer >= " << min << ", got '" << v << "'\n";
        std::exit(2);
      }
      return x;
    };
    if (a == "--weights") weight_paths.push_back(value());
    else if (a == "--reference") reference_path = value();
    else if (a == "--device") device = value();
    else if (a == "--width") width = int(integer(32));
    else if (a == "--height") height = int(integer(32));
    else if (a == "--views") views = int(integer(2));
    else if (a == "--windows") windows = int(integer(1));
    else if (a == "--validation-seed") seed = uint64_t(integer(0));
    else if (a == "--fp16") fp16 = true;
    else if (a == "--help" || a == "-h") {
      Usage();
      return 0;
    } else {
      std::cerr << "tandem_mvs_eval: unknown argument '" << a << "'\n";
      Usage();
      return 2;
    }
  }
  if (weight_paths.empty() && reference_path.empty()) {
    Usage();
    return 2;
  }
  auto description = mvs::DeviceDescription(device);
  if (!description.ok()) return Fail("--device", description.status());
  const bool cuda = device.rfind("cuda", 0) == 0;
  if (width == 0) width = cuda ? 640 : 160;
  if (height == 0) height = cuda ? 480 : 128;
  if (fp16 && !cuda) {
    std::cerr << "tandem_mvs_eval: --fp16 needs a CUDA device\n";
    return 2;
  }

  mvs::TrainingDataOptions data;  // the trainer's defaults (photometric effects on half the windows)
  data.width = width;
  data.height = height;
  data.num_views = views;
  if (Status s = data.Validate(); !s.ok()) return Fail("data", s);

  // Engines first, so that a bad file fails before the rendering.
  struct Engine {
    std::string name;
    std::unique_ptr<mvs::CvaMvsNet> net;
    std::unique_ptr<mvs::TorchScriptMvsNet> reference;
  };
  std::vector<Engine> engines;
  for (const std::string& path : weight_paths) {
    auto file = mvs::LoadWeightFile(path);
    if (!file.ok()) return Fail(path, file.status());
    mvs::MvsOptions o = file->options;
    o.num_views = views;
    o.device = device;
    std::vector<std::pair<std::string, mvs::MvsOptions>> variants = {{"fp32", o}};
    if (fp16) {
      o.precision = mvs::MvsPrecision::kFloat16;
      o.channels_last = true;
      variants.push_back({"fp16-cl", o});
    }
    const std::string base = path.substr(path.find_last_of('/') + 1);
    for (const auto& [variant, options] : variants) {
      auto net = mvs::CvaMvsNet::Create(options, file->weights);
      if (!net.ok()) return Fail(path, net.status());
      engines.push_back({base + " " + variant, std::move(*net), nullptr});
    }
  }
  if (!reference_path.empty()) {
    mvs::MvsOptions o;
    o.num_views = views;
    o.device = device;
    auto reference = mvs::TorchScriptMvsNet::Load(reference_path, o);
    if (!reference.ok()) return Fail(reference_path, reference.status());
    engines.push_back({"authors' module (" + reference_path.substr(reference_path.find_last_of('/') + 1) + ")", nullptr,
                       std::move(*reference)});
  }

  std::printf("tandem_mvs_eval: %s (%s), LibTorch %s; %dx%d, %d views; validation seed %llu, %d windows "
              "(window i * %d: one per room), photometric effects on a share of %.2f\n",
              device.c_str(), description->c_str(), mvs::TorchVersion().c_str(), width, height, views,
              (unsigned long long)seed, windows, data.windows_per_scene, data.photometric_probability);
  std::fflush(stdout);

  mvs::TrainingWindowSource source(data, seed);
  std::vector<Row> rows(engines.size());
  for (size_t e = 0; e < engines.size(); ++e) rows[e].engine = engines[e].name;
  for (int i = 0; i < windows; ++i) {
    auto w = source.Window(uint64_t(i) * uint64_t(data.windows_per_scene));
    if (!w.ok()) return Fail("window " + std::to_string(i), w.status());
    for (size_t e = 0; e < engines.size(); ++e) {
      const auto t0 = Clock::now();
      auto out = engines[e].net ? engines[e].net->Predict(w->window) : engines[e].reference->Predict(w->window);
      if (!out.ok()) return Fail(engines[e].name + " on window " + std::to_string(i), out.status());
      rows[e].seconds += std::chrono::duration<double>(Clock::now() - t0).count();
      Score(*w, out->depth, &rows[e]);
    }
    std::printf("  window %d: room seed %llu, frames %d-%d%s, depth range %.2f-%.2f m\n", i,
                (unsigned long long)w->scene_seed, w->first_frame, w->last_frame,
                w->photometric ? ", photometric" : "", w->window.depth_min_m, w->window.depth_max_m);
    std::fflush(stdout);
  }

  std::printf("\n%-58s %8s %8s %7s %7s %7s %7s %7s %10s %8s\n", "engine", "Abs cm", "AbsRel", "a1 %", "a2 %", "a3 %",
              "d1 %", "px %", "non-finite", "s/window");
  for (const Row& r : rows) {
    const eval::DepthMetrics m = r.metrics.MeanOverImages();
    std::printf("%-58s %8.2f %8.4f %7.2f %7.2f %7.2f %7.2f %7.2f %10zu %8.3f\n", r.engine.c_str(), m.abs_cm(),
                m.abs_rel, 100 * m.a1, 100 * m.a2, 100 * m.a3, 100 * m.d1,
                r.with_ground_truth ? 100.0 * double(r.predicted) / double(r.with_ground_truth) : 0.0, r.non_finite,
                r.seconds / std::max(1, r.windows));
  }
  std::printf("(mean over %d windows; a1/a2/a3: relative error < 10 / 1 / 0.1 %%; px: ground-truth pixels with a "
              "prediction; s/window includes the first, slow call)\n",
              windows);
  for (const Row& r : rows) {
    if (r.non_finite > 0) {
      std::printf("ERROR: %s predicted %zu non-finite depths\n", r.engine.c_str(), r.non_finite);
      return 3;
    }
  }
  return 0;
}

}  // namespace

int main(int argc, char** argv) { return Run(argc, argv); }
