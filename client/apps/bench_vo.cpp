// tandem_bench_vo: timings of the client VO on a synthetic sequence
// (640x480). Reports coarse tracking ms/frame, BA ms/keyframe, the offline
// throughput (every frame, tracker waits for the mapper) and a real-time
// run at 30 Hz (tracker and mapper concurrent; frames dropped when behind).
//
//   tandem_bench_vo --dataset DIR [--config configs/client/vo.yaml] [--frames N]
#include <cstdio>
#include <string>

#include "vo_app_common.h"

using namespace tandem;

int main(int argc, char** argv) {
  std::string dataset_dir, config;
  size_t frames = 300;
  for (int i = 1; i + 1 < argc; i += 2) {
    const std::string a = argv[i];
    if (a == "--dataset") dataset_dir = argv[i + 1];
    else if (a == "--config") config = argv[i + 1];
    else if (a == "--frames") frames = std::stoul(argv[i + 1]);
    else {
      std::fprintf(stderr, "unknown option %s\n", a.c_str());
      return 2;
    }
  }
  if (dataset_dir.empty()) {
    std::fprintf(stderr, "usage: tandem_bench_vo --dataset DIR [--config FILE] [--frames N]\n");
    return 2;
  }
  auto cfg = vo::app::LoadRunConfig(config);
  auto ds = OpenDataset(dataset_dir);
  if (!cfg.ok() || !ds.ok()) {
    std::fprintf(stderr, "error: %s\n", (!cfg.ok() ? cfg.status() : ds.status()).ToString().c_str());
    return 1;
  }
  std::shared_ptr<const Dataset> dataset(std::move(*ds));
  cfg->vo.verbose = false;
  for (bool real_time : {false, true}) {
    cfg->vo.real_time = real_time;
    auto r = vo::app::RunOnDataset(dataset, *cfg, false, 0, frames, false);
    if (!r.ok()) {
      std::fprintf(stderr, "error: %s\n", r.status().ToString().c_str());
      return 1;
    }
    const vo::VoStats& s = r->stats;
    const double track_ms = s.tracking_ms_total / std::max<size_t>(1, s.frames_tracked);
    const double frame_ms = s.frame_ms_total / std::max<size_t>(1, s.frames_in);
    const double kfs = double(std::max<size_t>(1, s.keyframes));
    std::printf("%-9s frames %zu tracked %zu dropped %zu keyframes %zu resets %zu | coarse tracking %.2f ms/frame, "
                "tracker thread %.2f ms/frame (%.0f fps capacity), BA %.1f ms/keyframe, mapping %.1f ms/keyframe, "
                "trace %.1f ms/frame | %.1f fps end to end\n"
                "%-9s thread CPU time: coarse tracking %.2f ms/frame, tracker thread %.2f ms/frame, BA %.1f ms/keyframe, "
                "mapping %.1f ms/keyframe\n",
                real_time ? "real-time" : "offline", s.frames_in, s.frames_tracked, s.frames_dropped, s.keyframes,
                s.resets, track_ms, frame_ms, 1000.0 / std::max(1e-3, frame_ms), s.ba_ms_total / kfs,
                s.mapping_kf_ms_total / kfs, s.trace_ms_total / std::max<size_t>(1, s.trace_jobs),
                double(s.frames_tracked) / r->wall_s, "", s.tracking_cpu_ms_total / std::max<size_t>(1, s.frames_tracked),
                s.frame_cpu_ms_total / std::max<size_t>(1, s.frames_in), s.ba_cpu_ms_total / kfs,
                s.mapping_kf_cpu_ms_total / kfs);
  }
  return 0;
}
