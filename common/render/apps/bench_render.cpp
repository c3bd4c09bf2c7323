// Benchmark of the synthetic renderer: ms/frame and frames/s at 640x480 with
// one thread and with all threads, for the clean and photometric presets.
//
//   tandem_bench_render [--frames N] [--seed N] [--threads N]

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <numeric>
#include <string>
#include <thread>
#include <vector>

#include "tandem/render/photometric.h"
#include "tandem/render/renderer.h"
#include "tandem/render/scene.h"
#include "tandem/render/trajectory.h"

namespace {

using namespace tandem;
using namespace tandem::render;

struct Timing {
  double median_ms, mean_ms;
};

Timing RenderAll(const Renderer& renderer, const std::vector<SE3>& poses, const PhotometricOptions* photometric,
                 uint64_t seed) {
  const std::vector<double> gains =
      photometric ? GenerateExposureGains(*photometric, int(poses.size()), 30.0, seed) : std::vector<double>();
  std::vector<double> ms;
  size_t checksum = 0;
  for (size_t i = 0; i < poses.size(); ++i) {
    const auto start = std::chrono::steady_clock::now();
    RenderedFrame frame;
    if (photometric) {
      const PhotometricParams params = FrameParams(*photometric, gains[i], seed, int(i));
      frame = renderer.RenderBlurred(poses[i], ShutterPoses(poses, int(i), *photometric), params);
    } else {
      frame = renderer.Render(poses[i]);
    }
    ms.push_back(std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - start).count());
    checksum += frame.rgb.data()[frame.rgb.size() / 2].g;
  }
  std::vector<double> sorted = ms;
  std::sort(sorted.begin(), sorted.end());
  if (checksum == size_t(-1)) std::printf("\n");  // keeps the frames observable
  return {sorted[sorted.size() / 2], std::accumulate(ms.begin(), ms.end(), 0.0) / double(ms.size())};
}

int Usage(const char* message) {
  std::fprintf(stderr, "error: %s\nusage: tandem_bench_render [--frames N] [--seed N] [--threads N]\n", message);
  return 2;
}

}  // namespace

int main(int argc, char** argv) {
  int frames = 120, threads = int(std::max(1u, std::thread::hardware_concurrency()));
  uint64_t seed = 1;
  for (int i = 1; i < argc; ++i) {
    const std::string flag = argv[i];
    if (i + 1 >= argc) return Usage(("missing value after " + flag).c_str());
    char* end = nullptr;
    const long long value = std::strtoll(argv[++i], &end, 10);
    if (*end != '\0' || value < 1) return Usage(("bad value for " + flag).c_str());
    if (flag == "--frames") {
      frames = int(value);
    } else if (flag == "--seed") {
      seed = uint64_t(value);
    } else if (flag == "--threads") {
      threads = int(value);
    } else {
      return Usage(("unknown flag " + flag).c_str());
    }
  }

  const StatusOr<Scene> scene = GenerateScene(SceneOptions{}, seed);
  if (!scene.ok()) return Usage(scene.status().ToString().c_str());
  TrajectoryOptions trajectory_options;
  trajectory_options.num_frames = frames;
  const StatusOr<std::vector<SE3>> poses = GenerateTrajectory(*scene, trajectory_options, seed);
  if (!poses.ok()) return Usage(poses.status().ToString().c_str());
  const PinholeCamera camera = DefaultCamera();
  const PhotometricOptions preset = PhotometricPreset();

  std::printf("tandem_bench_render: %dx%d, %d frames, seed %llu, %zu objects, %zu triangles, %u hardware threads\n",
              camera.width, camera.height, frames, static_cast<unsigned long long>(seed), scene->objects().size(),
              scene->mesh().triangles.size(), std::thread::hardware_concurrency());
  std::printf("photometric = exposure+vignetting+gamma+noise+motion blur (%d views per frame)\n\n",
              preset.motion_blur_samples);
  std::printf("%-12s %8s %12s %10s %10s %10s\n", "preset", "threads", "median ms", "mean ms", "frames/s", "speedup");
  for (const bool photometric : {false, true}) {
    double single_mean = 0.0;
    std::vector<int> thread_counts = {1};
    if (threads > 1) thread_counts.push_back(threads);
    for (int t : thread_counts) {
      RenderOptions options;
      options.num_threads = t;
      const Renderer renderer(*scene, camera, options);
      renderer.Render(poses->front());  // warm-up
      const Timing timing = RenderAll(renderer, *poses, photometric ? &preset : nullptr, seed);
      if (t == 1) single_mean = timing.mean_ms;
      std::printf("%-12s %8d %12.2f %10.2f %10.1f %9.2fx\n", photometric ? "photometric" : "clean", t,
                  timing.median_ms, timing.mean_ms, 1000.0 / timing.mean_ms, single_mean / timing.mean_ms);
    }
  }
  return 0;
}
