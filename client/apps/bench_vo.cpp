// tandem_bench_vo: timings and accuracy of the client VO (640x480).
//
//   tandem_bench_vo --dataset DIR [--dataset DIR ...] [--config FILE] [--frames N]
//                   [--mode timing|solvers|accuracy] [--runs N] [--run-mode threaded|real-time|offline]
//
// timing (default), per dataset: coarse tracking ms/frame, BA ms/keyframe,
//   frames/s end to end, offline (every frame; the tracker waits for the
//   mapper at keyframes only) and real time (30 Hz input, tracker and mapper
//   concurrent, frames dropped when behind).
// solvers: the same offline run with the Ceres BA and with the own
//   Levenberg-Marquardt, in this process one after the other: BA ms per
//   keyframe (wall and thread CPU), ATE, frames/s. Ceres/LM ratios last.
// accuracy: N runs per dataset (default 5) in --run-mode: threaded (default:
//   tracker and BA concurrent, the tracker never waits for the BA, every
//   frame processed; runs differ through thread timing), real-time (the
//   same at 30 Hz input with frame drops: on a machine busy with other work
//   it measures the machine) or offline (repeatable: N identical runs):
//   ATE (Sim(3)) per run, mean and spread; a run with a reset or under 80 % of the frames
//   tracked is a failure, listed and left out of the mean. A dataset without
//   motion (ground truth within 1 cm, or none: EuRoC static) gets the
//   tracker-only motion check instead (the VO rightly refuses to initialise
//   there): largest translation of any frame tracked against the first with
//   a constant-depth plane.
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <string>
#include <vector>

#include "tandem/eval/trajectory_metrics.h"
#include "vo_app_common.h"

using namespace tandem;

namespace {

double Ate(const Dataset& ds, const Trajectory& est) {
  if (ds.ground_truth().empty() || est.size() < 3) return NAN;
  eval::TrajectoryEvalOptions eo;
  eo.alignment = eval::AlignmentMode::kSim3;
  auto ev = eval::EvaluateTrajectory(ds.ground_truth(), est, eo);
  return ev.ok() ? ev->ate.translation_m.rmse : NAN;
}

struct Row {
  vo::VoStats s;
  double wall_s = 0, ate_m = NAN;
  bool lost = false;
  size_t poses = 0;
};

StatusOr<Row> RunOnce(std::shared_ptr<const Dataset> ds, const vo::app::RunConfig& cfg, size_t frames) {
  TANDEM_ASSIGN_OR_RETURN(vo::app::RunResult r, vo::app::RunOnDataset(ds, cfg, false, 0, frames, false));
  Row row;
  row.s = r.stats;
  row.wall_s = r.wall_s;
  row.lost = r.lost;
  row.poses = r.frames.size();
  row.ate_m = Ate(*ds, r.frames);
  return row;
}

double PerKf(double total, const vo::VoStats& s) { return total / double(std::max<size_t>(1, s.keyframes)); }
double PerFrame(double total, size_t n) { return total / double(std::max<size_t>(1, n)); }

void PrintTiming(const char* label, const Row& r) {
  const vo::VoStats& s = r.s;
  const double frame_ms = PerFrame(s.frame_ms_total, s.frames_in);
  std::printf("%-10s frames %zu tracked %zu dropped %zu keyframes %zu resets %zu | coarse tracking %.2f ms/frame, "
              "tracker thread %.2f ms/frame (%.0f fps capacity), BA %.1f ms/keyframe, mapping %.1f ms/keyframe, "
              "trace %.1f ms/frame | %.1f fps end to end | ATE %.2f cm\n"
              "%-10s thread CPU time: coarse tracking %.2f ms/frame, tracker thread %.2f ms/frame, BA %.1f ms/keyframe, "
              "mapping %.1f ms/keyframe\n",
              label, s.frames_in, s.frames_tracked, s.frames_dropped, s.keyframes, s.resets,
              PerFrame(s.tracking_ms_total, s.frames_tracked), frame_ms, 1000.0 / std::max(1e-3, frame_ms),
              PerKf(s.ba_ms_total, s), PerKf(s.mapping_kf_ms_total, s), PerFrame(s.trace_ms_total, s.trace_jobs),
              double(s.frames_in) / r.wall_s, 100 * r.ate_m, "", PerFrame(s.tracking_cpu_ms_total, s.frames_tracked),
              PerFrame(s.frame_cpu_ms_total, s.frames_in), PerKf(s.ba_cpu_ms_total, s),
              PerKf(s.mapping_kf_cpu_ms_total, s));
}

/// Largest translation (m) of a frame tracked against the first one with a
/// plane at 2 m as its depth; -1 when a frame fails to track.
double StaticMotion(const Dataset& ds, const vo::VoOptions& opt) {
  auto first = ds.Load(0);
  if (!first.ok()) return -1;
  const PinholeCamera& cam = ds.camera();
  const vo::FramePyramid kf = vo::FramePyramid::Build(vo::SmoothBinomial3(first->gray), cam, opt.tracker.pyramid_levels);
  const vo::TrackingReference ref = vo::TrackingReference::Build(
      kf, vo::MakeDepthBuffer(cam.width, cam.height, {}, DepthMap(cam.width, cam.height, 2.0f), vo::DepthMode::kDense),
      opt.tracker);
  vo::CoarseTracker tracker(opt.tracker);
  double worst = 0;
  for (size_t i = 1; i < ds.size(); ++i) {
    auto f = ds.Load(i);
    if (!f.ok()) return -1;
    const vo::TrackResult r =
        tracker.Track(ref, vo::FramePyramid::Build(vo::SmoothBinomial3(f->gray), cam, opt.tracker.pyramid_levels), SE3(), {});
    if (!r.ok) return -1;
    worst = std::max(worst, r.T_frame_ref.translation().norm());
  }
  return worst;
}

int Usage() {
  std::fprintf(stderr,
               "usage: tandem_bench_vo --dataset DIR [--dataset DIR ...] [--config FILE] [--frames N]\n"
               "                       [--mode timing|solvers|accuracy] [--runs N] [--run-mode threaded|real-time|offline]\n");
  return 2;
}

}  // namespace

int main(int argc, char** argv) {
  std::vector<std::string> dataset_dirs;
  std::string config, mode = "timing", run_mode = "threaded";
  size_t frames = 300;
  int runs = 5;
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    if (i + 1 >= argc) return Usage();
    const std::string v = argv[++i];
    if (a == "--dataset") dataset_dirs.push_back(v);
    else if (a == "--config") config = v;
    else if (a == "--frames") frames = std::stoul(v);
    else if (a == "--mode") mode = v;
    else if (a == "--runs") runs = std::stoi(v);
    else if (a == "--run-mode") run_mode = v;
    else {
      std::fprintf(stderr, "unknown option %s\n", a.c_str());
      return Usage();
    }
  }
  if (dataset_dirs.empty()) return Usage();
  if (mode != "timing" && mode != "solvers" && mode != "accuracy") {
    std::fprintf(stderr, "--mode must be timing, solvers or accuracy (got '%s')\n", mode.c_str());
    return 2;
  }
  if (run_mode != "offline" && run_mode != "real-time" && run_mode != "threaded") {
    std::fprintf(stderr, "--run-mode must be threaded, real-time or offline (got '%s')\n", run_mode.c_str());
    return 2;
  }
  if (runs < 1 || runs > 100) {
    std::fprintf(stderr, "--runs must lie in [1, 100] (got %d)\n", runs);
    return 2;
  }
  auto cfg = vo::app::LoadRunConfig(config);
  if (!cfg.ok()) {
    std::fprintf(stderr, "error: %s\n", cfg.status().ToString().c_str());
    return 1;
  }
  cfg->vo.verbose = false;
  if (mode == "accuracy")
    std::printf("| sequence | runs | failures | ATE Sim(3) mean | spread (min-max) | std | per run (cm) |\n"
                "|---|---|---|---|---|---|---|\n");
  for (const std::string& dir : dataset_dirs) {
    auto ds = OpenDataset(dir);
    if (!ds.ok()) {
      std::fprintf(stderr, "error: %s\n", ds.status().ToString().c_str());
      return 1;
    }
    std::shared_ptr<const Dataset> dataset(std::move(*ds));
    if (mode == "timing") {
      std::printf("%s (solver %s)\n", dir.c_str(), vo::BaSolverName(cfg->vo.window.solver));
      for (bool real_time : {false, true}) {
        vo::app::RunConfig c = *cfg;
        c.vo.real_time = real_time;
        auto r = RunOnce(dataset, c, frames);
        if (!r.ok()) {
          std::fprintf(stderr, "error: %s\n", r.status().ToString().c_str());
          return 1;
        }
        PrintTiming(real_time ? "real-time" : "offline", *r);
      }
    } else if (mode == "solvers") {
      std::printf("%s (offline)\n", dir.c_str());
      Row rows[2];
      const vo::BaSolver solvers[2] = {vo::BaSolver::kOwnLm, vo::BaSolver::kCeres};
      for (int k = 0; k < 2; ++k) {
        vo::app::RunConfig c = *cfg;
        c.vo.real_time = false;
        c.vo.window.solver = solvers[k];
        auto r = RunOnce(dataset, c, frames);
        if (!r.ok()) {
          std::fprintf(stderr, "error: %s\n", r.status().ToString().c_str());
          return 1;
        }
        rows[k] = *r;
        PrintTiming(vo::BaSolverName(solvers[k]), rows[k]);
      }
      std::printf("ratio ceres/lm: BA wall %.2f, BA thread CPU %.2f, fps %.2f; ATE %.2f cm (ceres) vs %.2f cm (lm)\n",
                  PerKf(rows[1].s.ba_ms_total, rows[1].s) / PerKf(rows[0].s.ba_ms_total, rows[0].s),
                  PerKf(rows[1].s.ba_cpu_ms_total, rows[1].s) / PerKf(rows[0].s.ba_cpu_ms_total, rows[0].s),
                  (rows[1].s.frames_in / rows[1].wall_s) / (rows[0].s.frames_in / rows[0].wall_s),
                  100 * rows[1].ate_m, 100 * rows[0].ate_m);
    } else {
      // A static camera (ground truth within 1 cm of its first pose, or none).
      double gt_extent = 0;
      for (const auto& p : dataset->ground_truth())
        gt_extent = std::max(gt_extent, (p.T_world_cam.translation() - dataset->ground_truth().front().T_world_cam.translation()).norm());
      if (dataset->ground_truth().empty() || gt_extent < 0.01) {
        const double motion = StaticMotion(*dataset, cfg->vo);
        std::printf("| %s | tracker only | %s | max motion %.2f mm | | | (static camera: the VO does not initialise) |\n",
                    dir.c_str(), motion < 0 ? "1 (a frame failed)" : "0", 1000 * motion);
        std::fflush(stdout);
        continue;
      }
      std::vector<double> ates;
      std::string per_run;
      int failures = 0;
      for (int k = 0; k < runs; ++k) {
        vo::app::RunConfig c = *cfg;
        c.vo.real_time = run_mode == "real-time";
        if (run_mode == "threaded") c.vo.offline_keyframe_lag = -1;
        auto r = RunOnce(dataset, c, frames);
        if (!r.ok()) {
          std::fprintf(stderr, "error: %s\n", r.status().ToString().c_str());
          return 1;
        }
        char buf[96];
        if (r->lost || !std::isfinite(r->ate_m)) {
          ++failures;
          std::snprintf(buf, sizeof buf, "%sFAIL(%zu/%zu poses, %zu resets)", per_run.empty() ? "" : " ", r->poses,
                        r->s.frames_in, r->s.resets);
        } else {
          ates.push_back(r->ate_m);
          std::snprintf(buf, sizeof buf, "%s%.2f", per_run.empty() ? "" : " ", 100 * r->ate_m);
        }
        per_run += buf;
      }
      double mean = 0, var = 0;
      for (double a : ates) mean += a / double(ates.size());
      for (double a : ates) var += (a - mean) * (a - mean) / double(ates.size());
      const auto [mn, mx] = std::minmax_element(ates.begin(), ates.end());
      if (ates.empty())
        std::printf("| %s | %d | %d | - | - | - | %s |\n", dir.c_str(), runs, failures, per_run.c_str());
      else
        std::printf("| %s | %d | %d | %.2f cm | %.2f-%.2f cm | %.2f cm | %s |\n", dir.c_str(), runs, failures,
                    100 * mean, 100 * *mn, 100 * *mx, 100 * std::sqrt(var), per_run.c_str());
    }
    std::fflush(stdout);
  }
  return 0;
}
