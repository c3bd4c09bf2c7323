// tandem_vo_run: runs the client VO over a dataset, writes the frame and
// keyframe trajectories (TUM format) and prints rates and, when the dataset
// has ground truth, the ATE after Sim(3) alignment.
#include <cstdio>
#include <cstring>
#include <string>

#include "tandem/common/io.h"
#include "tandem/eval/trajectory_metrics.h"
#include "vo_app_common.h"

using namespace tandem;

namespace {
void Usage() {
  std::fprintf(stderr,
               "usage: tandem_vo_run --dataset DIR --out traj.txt [--config configs/client/vo.yaml]\n"
               "                     [--keyframes-out kf.txt] [--depth-mode sparse|combined|dense] [--dense-from-gt]\n"
               "                     [--real-time] [--solver ceres|lm] [--first N] [--last N] [--quiet]\n");
}
}  // namespace

int main(int argc, char** argv) {
  std::string dataset_dir, out, kf_out, config, depth_mode, solver;
  bool dense_gt = false, real_time = false, quiet = false;
  size_t first = 0, last = SIZE_MAX;
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    auto next = [&]() -> std::string {
      if (i + 1 >= argc) {
        std::fprintf(stderr, "%s needs a value\n", a.c_str());
        std::exit(2);
      }
      return argv[++i];
    };
    if (a == "--dataset") dataset_dir = next();
    else if (a == "--out") out = next();
    else if (a == "--keyframes-out") kf_out = next();
    else if (a == "--config") config = next();
    else if (a == "--depth-mode") depth_mode = next();
    else if (a == "--dense-from-gt") dense_gt = true;
    else if (a == "--real-time") real_time = true;
    else if (a == "--solver") solver = next();
    else if (a == "--quiet") quiet = true;
    else if (a == "--first") first = std::stoul(next());
    else if (a == "--last") last = std::stoul(next());
    else {
      Usage();
      return 2;
    }
  }
  if (dataset_dir.empty() || out.empty()) {
    Usage();
    return 2;
  }
  auto cfg = vo::app::LoadRunConfig(config);
  if (!cfg.ok()) {
    std::fprintf(stderr, "error: %s\n", cfg.status().ToString().c_str());
    return 1;
  }
  if (!depth_mode.empty()) {
    auto m = vo::ParseDepthMode(depth_mode);
    if (!m.ok()) {
      std::fprintf(stderr, "error: --depth-mode: %s\n", m.status().message().c_str());
      return 2;
    }
    cfg->vo.depth_mode = *m;
  }
  if (!solver.empty()) {
    auto b = vo::ParseBaSolver(solver);
    if (!b.ok()) {
      std::fprintf(stderr, "error: --solver: %s\n", b.status().message().c_str());
      return 2;
    }
    cfg->vo.window.solver = *b;
  }
  if (real_time) cfg->vo.real_time = true;
  if (quiet) cfg->vo.verbose = false;
  if (dense_gt && cfg->vo.depth_mode == vo::DepthMode::kSparse) cfg->vo.depth_mode = vo::DepthMode::kCombined;
  auto ds = OpenDataset(dataset_dir);
  if (!ds.ok()) {
    std::fprintf(stderr, "error: %s\n", ds.status().ToString().c_str());
    return 1;
  }
  std::shared_ptr<const Dataset> dataset(std::move(*ds));
  auto r = vo::app::RunOnDataset(dataset, *cfg, dense_gt, first, last, !quiet);
  if (!r.ok()) {
    std::fprintf(stderr, "error: %s\n", r.status().ToString().c_str());
    return 1;
  }
  Status st = WriteTumTrajectory(out, r->frames);
  if (st.ok() && !kf_out.empty()) st = WriteTumTrajectory(kf_out, r->keyframes);
  if (!st.ok()) {
    std::fprintf(stderr, "error: %s\n", st.ToString().c_str());
    return 1;
  }
  const vo::VoStats& s = r->stats;
  std::printf("frames in %zu, tracked %zu, dropped %zu, keyframes %zu, resets %zu, init failures %zu\n", s.frames_in,
              s.frames_tracked, s.frames_dropped, s.keyframes, s.resets, s.init_failures);
  std::printf("coarse tracking %.2f ms/frame, tracker thread %.2f ms/frame, BA %.1f ms/keyframe, mapping %.1f ms/keyframe, "
              "%.1f fps end to end\n",
              s.tracking_ms_total / std::max<size_t>(1, s.frames_tracked),
              s.frame_ms_total / std::max<size_t>(1, s.frames_in), s.ba_ms_total / std::max<size_t>(1, s.keyframes),
              s.mapping_kf_ms_total / std::max<size_t>(1, s.keyframes), double(s.frames_in) / r->wall_s);
  std::printf("thread CPU time: coarse tracking %.2f ms/frame, BA %.1f ms/keyframe, mapping %.1f ms/keyframe\n",
              s.tracking_cpu_ms_total / std::max<size_t>(1, s.frames_tracked),
              s.ba_cpu_ms_total / std::max<size_t>(1, s.keyframes),
              s.mapping_kf_cpu_ms_total / std::max<size_t>(1, s.keyframes));
  if (!dataset->ground_truth().empty() && r->frames.size() >= 3) {
    eval::TrajectoryEvalOptions eo;
    eo.alignment = eval::AlignmentMode::kSim3;
    auto ev = eval::EvaluateTrajectory(dataset->ground_truth(), r->frames, eo);
    if (ev.ok())
      std::printf("ATE (Sim3) rmse %.4f m over %zu poses (scale %.3f)%s\n", ev->ate.translation_m.rmse,
                  ev->ate.translation_m.count, ev->ate.T_ref_est.scale(), r->lost ? "  [TRACKING LOST]" : "");
    else
      std::printf("ATE: %s\n", ev.status().ToString().c_str());
  }
  return r->lost ? 3 : 0;
}
