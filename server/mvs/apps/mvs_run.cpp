// tandem_mvs_run: predicts the depth of one keyframe window of a recorded
// sequence with CVA-MVSNet and compares it with the ground truth.
//
//   tandem_mvs_run --sequence DIR --model FILE.pt|FILE.safetensors [--engine project|reference|both]
//                  [--first N] [--step N] [--views N] [--downscale 1|2|4]
//                  [--depth-min M] [--depth-max M] [--discard-percentage P] [--device cpu|cuda]
//
// The window is frames first, first+step, ... (views of them); the reference
// is the second-newest. "project" imports the TorchScript file's weights into
// the project's network; "reference" runs the TorchScript module itself;
// "both" runs both and also prints their largest depth difference.
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <iostream>
#include <string>

#include "tandem/dataset/dataset.h"
#include "tandem/eval/depth_metrics.h"
#include "tandem/mvs/cva_mvsnet.h"
#include "tandem/mvs/torchscript_mvsnet.h"
#include "tandem/mvs/weight_file.h"

namespace {

using namespace tandem;
using Clock = std::chrono::steady_clock;

void Usage() {
  std::cerr << "usage: tandem_mvs_run --sequence DIR --model FILE.pt [--engine project|reference|both]\n"
               "                      [--first N] [--step N] [--views N] [--downscale 1|2|4]\n"
               "                      [--depth-min M] [--depth-max M] [--discard-percentage P] [--device D] [--fp16]\n"
               "Predicts the depth of the second-newest frame of the window first, first+step, ...\n"
               "and prints depth metrics against the sequence's ground truth and the time.\n";
}

// Averages factor x factor blocks (the image sides must be divisible).
ImageRgb DownscaleRgb(const ImageRgb& in, int f) {
  if (f == 1) return in;
  ImageRgb out(in.width() / f, in.height() / f);
  for (int y = 0; y < out.height(); ++y)
    for (int x = 0; x < out.width(); ++x) {
      int r = 0, g = 0, b = 0;
      for (int dy = 0; dy < f; ++dy)
        for (int dx = 0; dx < f; ++dx) {
          const Rgb8& p = in(x * f + dx, y * f + dy);
          r += p.r, g += p.g, b += p.b;
        }
      const int n = f * f;
      out(x, y) = Rgb8{uint8_t((r + n / 2) / n), uint8_t((g + n / 2) / n), uint8_t((b + n / 2) / n)};
    }
  return out;
}

int Fail(const Status& s) {
  std::cerr << "tandem_mvs_run: " << s.ToString() << "\n";
  return 1;
}

void PrintResult(const std::string& engine, const mvs::MvsOutput& out, const DepthMap& gt, double ms) {
  std::printf("%-9s time %.0f ms", engine.c_str(), ms);
  if (gt.empty()) {
    std::printf(" (the sequence has no ground-truth depth)\n");
    return;
  }
  auto m = eval::ComputeDepthMetrics(gt, out.depth);
  if (!m.ok()) {
    std::printf(" metrics: %s\n", m.status().ToString().c_str());
    return;
  }
  std::printf("  abs %.2f cm  abs_rel %.4f  rmse %.4f m  a1 %.1f %%  a2 %.1f %%  d1 %.1f %%  (%zu px)\n", m->abs_cm(),
              m->abs_rel, m->rmse_m, 100 * m->a1, 100 * m->a2, 100 * m->d1, m->num_valid);
}

int Run(int argc, char** argv) {
  std::string sequence, model, engine = "project";
  int first = 0, step = 10, downscale = 1;
  mvs::MvsOptions options;
  double depth_min = 0.01, depth_max = 10.0;
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    auto value = [&]() -> std::string {
      if (i + 1 >= argc) {
        std::cerr << "tandem_mvs_run: " << a << " needs a value\n";
        std::exit(2);
      }
      return argv[++i];
    };
    auto number = [&]() {
      const std::string v = value();
      char* end = nullptr;
      const double x = std::strtod(v.c_str(), &end);
      if (v.empty() || *end || !std::isfinite(x)) {
        std::cerr << "tandem_mvs_run: " << a << " needs a number, got '" << v << "'\n";
        std::exit(2);
      }
      return x;
    };
    auto integer = [&](int min) {
      const double x = number();
      if (x != std::floor(x) || x < min) {
        std::cerr << "tandem_mvs_run: " << a << " needs an integer >= " << min << "\n";
        std::exit(2);
      }
      return int(x);
    };
    if (a == "--sequence") sequence = value();
    else if (a == "--model") model = value();
    else if (a == "--engine") engine = value();
    else if (a == "--first") first = integer(0);
    else if (a == "--step") step = integer(1);
    else if (a == "--views") options.num_views = integer(2);
    else if (a == "--downscale") downscale = integer(1);
    else if (a == "--depth-min") depth_min = number();
    else if (a == "--depth-max") depth_max = number();
    else if (a == "--discard-percentage") options.discard_percentage = number();
    else if (a == "--device") options.device = value();
    else if (a == "--fp16") options.precision = mvs::MvsPrecision::kFloat16;
    else if (a == "-h" || a == "--help") {
      Usage();
      return 0;
    } else {
      std::cerr << "tandem_mvs_run: unknown argument '" << a << "'\n";
      Usage();
      return 2;
    }
  }
  if (sequence.empty() || model.empty()) {
    Usage();
    return 2;
  }
  if (engine != "project" && engine != "reference" && engine != "both") {
    std::cerr << "tandem_mvs_run: --engine must be project, reference or both\n";
    return 2;
  }
  if (engine != "project" && model.size() > 12 && model.compare(model.size() - 12, 12, ".safetensors") == 0) {
    std::cerr << "tandem_mvs_run: a .safetensors weight file runs with --engine project only\n";
    return 2;
  }
  if (downscale != 1 && downscale != 2 && downscale != 4) {
    std::cerr << "tandem_mvs_run: --downscale must be 1, 2 or 4\n";
    return 2;
  }
  auto dataset = OpenDataset(sequence);
  if (!dataset.ok()) return Fail(dataset.status());
  const Dataset& data = **dataset;

  mvs::MvsWindow window;
  const PinholeCamera& camera = data.camera();
  window.camera = camera.Resized(camera.width / downscale, camera.height / downscale);
  window.depth_min_m = depth_min;
  window.depth_max_m = depth_max;
  DepthMap gt;
  for (int v = 0; v < options.num_views; ++v) {
    const size_t index = size_t(first) + size_t(v) * size_t(step);
    if (index >= data.size()) {
      return Fail(OutOfRange("frame " + std::to_string(index) + " is past the sequence's " +
                             std::to_string(data.size()) + " frames (lower --first, --step or --views)"));
    }
    auto frame = data.Load(index);
    if (!frame.ok()) return Fail(frame.status());
    if (!frame->has_pose) return Fail(FailedPrecondition("frame " + std::to_string(index) + " has no ground-truth pose"));
    window.images.push_back(DownscaleRgb(frame->rgb, downscale));
    window.T_world_cam.push_back(frame->T_world_cam);
    if (v == options.num_views - 2) {
      gt = frame->depth;
      for (int f = downscale; f > 1 && !gt.empty(); f /= 2) gt = DownsampleDepth2x(gt);
      std::printf("window: frames %d..%zu step %d, reference frame %zu, %dx%d, depth range [%g, %g] m\n", first,
                  size_t(first) + size_t(options.num_views - 1) * size_t(step), step, index, window.camera.width,
                  window.camera.height, depth_min, depth_max);
    }
  }
  if (Status s = mvs::ValidateWindow(window, options); !s.ok()) return Fail(s);

  mvs::MvsOutput project_out, reference_out;
  if (engine != "reference") {
    auto t0 = Clock::now();
    const bool weight_file = model.size() > 12 && model.compare(model.size() - 12, 12, ".safetensors") == 0;
    StatusOr<mvs::MvsWeights> weights = mvs::MvsWeights();
    if (weight_file) {
      auto file = mvs::LoadWeightFile(model, options);
      if (!file.ok()) return Fail(file.status());
      weights = file->weights;
    } else {
      weights = mvs::ImportTorchScriptWeights(model, options);
    }
    if (!weights.ok()) return Fail(weights.status());
    auto net = mvs::CvaMvsNet::Create(options, *weights);
    if (!net.ok()) return Fail(net.status());
    auto t1 = Clock::now();
    std::printf("imported %zu tensors (%zu values) in %.0f ms\n", weights->num_tensors(), weights->num_values(),
                std::chrono::duration<double, std::milli>(t1 - t0).count());
    auto out = (*net)->Predict(window);
    if (!out.ok()) return Fail(out.status());
    project_out = std::move(*out);
    PrintResult("project", project_out, gt, std::chrono::duration<double, std::milli>(Clock::now() - t1).count());
  }
  if (engine != "project") {
    auto ref = mvs::TorchScriptMvsNet::Load(model, options);
    if (!ref.ok()) return Fail(ref.status());
    auto t0 = Clock::now();
    auto out = (*ref)->Predict(window);
    if (!out.ok()) return Fail(out.status());
    reference_out = std::move(*out);
    PrintResult("reference", reference_out, gt, std::chrono::duration<double, std::milli>(Clock::now() - t0).count());
  }
  if (engine == "both") {
    double max_diff = 0.0, max_conf_diff = 0.0;
    for (size_t i = 0; i < project_out.depth.size(); ++i) {
      max_diff = std::max(max_diff, double(std::abs(project_out.depth.data()[i] - reference_out.depth.data()[i])));
      max_conf_diff = std::max(
          max_conf_diff, double(std::abs(project_out.confidence.data()[i] - reference_out.confidence.data()[i])));
    }
    std::printf("max |depth difference| %.3g m = %.3g of the depth range; max |confidence difference| %.3g\n", max_diff,
                max_diff / (depth_max - depth_min), max_conf_diff);
  }
  return 0;
}

}  // namespace

int main(int argc, char** argv) { return Run(argc, argv); }
