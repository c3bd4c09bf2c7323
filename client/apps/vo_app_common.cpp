#include "vo_app_common.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <thread>
#include <cstdio>

#include "tandem/common/config.h"

namespace tandem::vo::app {

StatusOr<RunConfig> LoadRunConfig(const std::string& path) {
  RunConfig c;
  if (path.empty()) return c;
  TANDEM_ASSIGN_OR_RETURN(ConfigReader cfg, ConfigReader::FromFile(path));
  VoOptions& o = c.vo;
  std::string mode = DepthModeName(o.depth_mode);
  TANDEM_RETURN_IF_ERROR(cfg.GetChoice("depth_mode", &mode, {"sparse", "combined", "dense"}));
  o.depth_mode = ParseDepthMode(mode).value();
  TANDEM_RETURN_IF_ERROR(cfg.Get("real_time", &o.real_time));
  TANDEM_RETURN_IF_ERROR(cfg.Get("input_queue_capacity", &o.input_queue_capacity, 1, 64));
  TANDEM_RETURN_IF_ERROR(cfg.Get("smooth_input", &o.smooth_input));
  TANDEM_RETURN_IF_ERROR(cfg.Get("offline_keyframe_lag", &o.offline_keyframe_lag, -1, 30));
  TANDEM_RETURN_IF_ERROR(cfg.Get("verbose", &o.verbose));
  ConfigReader t = cfg.Section("tracker");
  TANDEM_RETURN_IF_ERROR(t.Get("pyramid_levels", &o.tracker.pyramid_levels, 1, 8));
  TANDEM_RETURN_IF_ERROR(t.Get("max_points_per_level", &o.tracker.max_points_per_level, 50, 1000000));
  TANDEM_RETURN_IF_ERROR(t.Get("min_dense_gradient", &o.tracker.min_dense_gradient, 0.0, 255.0));
  TANDEM_RETURN_IF_ERROR(t.Get("huber_threshold", &o.tracker.huber_threshold, 0.1, 255.0));
  TANDEM_RETURN_IF_ERROR(t.Get("outlier_threshold", &o.tracker.outlier_threshold, 0.1, 255.0));
  TANDEM_RETURN_IF_ERROR(t.Get("max_iterations", &o.tracker.max_iterations, 1, 100));
  TANDEM_RETURN_IF_ERROR(t.Get("retrack_factor", &o.tracker.retrack_factor, 1.0, 10.0));
  TANDEM_RETURN_IF_ERROR(t.Get("affine_prior_weight", &o.tracker.affine_prior_weight, 0.0, 1e6));
  ConfigReader p = cfg.Section("points");
  TANDEM_RETURN_IF_ERROR(p.Get("target_points", &o.points.target_points, 10, 100000));
  TANDEM_RETURN_IF_ERROR(p.Get("region_size_px", &o.points.region_size_px, 8, 512));
  TANDEM_RETURN_IF_ERROR(p.Get("gradient_threshold_add", &o.points.gradient_threshold_add, 0.0, 100.0));
  ConfigReader tr = cfg.Section("tracer");
  TANDEM_RETURN_IF_ERROR(tr.Get("max_search_px", &o.tracer.max_search_px, 5.0, 500.0));
  TANDEM_RETURN_IF_ERROR(tr.Get("min_quality", &o.tracer.min_quality, 1.0, 100.0));
  TANDEM_RETURN_IF_ERROR(tr.Get("max_interval_px", &o.tracer.max_interval_px, 0.1, 100.0));
  ConfigReader w = cfg.Section("window");
  std::string solver = BaSolverName(o.window.solver);
  TANDEM_RETURN_IF_ERROR(w.GetChoice("solver", &solver, {"ceres", "lm"}));
  o.window.solver = ParseBaSolver(solver).value();
  std::string linear_solver = o.window.ceres_sparse_schur ? "sparse_schur" : "dense_schur";
  TANDEM_RETURN_IF_ERROR(w.GetChoice("ceres_linear_solver", &linear_solver, {"dense_schur", "sparse_schur"}));
  o.window.ceres_sparse_schur = linear_solver == "sparse_schur";
  TANDEM_RETURN_IF_ERROR(w.Get("max_keyframes", &o.window.max_keyframes, 3, 12));
  TANDEM_RETURN_IF_ERROR(w.Get("target_active_points", &o.window.target_active_points, 50, 100000));
  TANDEM_RETURN_IF_ERROR(w.Get("max_iterations", &o.window.max_iterations, 1, 100));
  TANDEM_RETURN_IF_ERROR(w.Get("max_solver_time_s", &o.window.max_solver_time_s, 0.001, 100.0));
  TANDEM_RETURN_IF_ERROR(w.Get("huber_threshold", &o.window.huber_threshold, 0.1, 255.0));
  TANDEM_RETURN_IF_ERROR(w.Get("num_threads", &o.window.num_threads, 1, 64));
  ConfigReader k = cfg.Section("keyframe");
  TANDEM_RETURN_IF_ERROR(k.Get("translation_flow_px", &o.kf_translation_flow_px, 0.1, 1000.0));
  TANDEM_RETURN_IF_ERROR(k.Get("flow_px", &o.kf_flow_px, 0.1, 1000.0));
  TANDEM_RETURN_IF_ERROR(k.Get("log_brightness", &o.kf_log_brightness, 0.01, 10.0));
  TANDEM_RETURN_IF_ERROR(k.Get("rmse_factor", &o.kf_rmse_factor, 1.01, 100.0));
  ConfigReader in = cfg.Section("initializer");
  TANDEM_RETURN_IF_ERROR(in.Get("min_parallax_px", &o.initializer.min_parallax_px, 0.5, 500.0));
  TANDEM_RETURN_IF_ERROR(in.Get("max_frames", &o.initializer.max_frames, 2, 10000));
  TANDEM_RETURN_IF_ERROR(in.Get("num_features", &o.initializer.num_features, 50, 10000));
  ConfigReader ph = cfg.Section("photometric");
  TANDEM_RETURN_IF_ERROR(ph.Get("gamma", &c.photometric_gamma, 0.2, 5.0));
  TANDEM_RETURN_IF_ERROR(ph.Get("vignette_strength", &c.photometric_vignette_strength, 0.0, 0.99));
  TANDEM_RETURN_IF_ERROR(ph.Get("response_file", &c.photometric_response_file));
  TANDEM_RETURN_IF_ERROR(ph.Get("vignette_file", &c.photometric_vignette_file));
  TANDEM_RETURN_IF_ERROR(ph.Get("use_exposure", &c.use_exposure));
  TANDEM_RETURN_IF_ERROR(cfg.Finish());
  TANDEM_RETURN_IF_ERROR(o.Validate());
  return c;
}

StatusOr<PhotometricCalibration> MakeCalibration(const RunConfig& cfg, const PinholeCamera& cam,
                                                 const Rectifier* rectifier) {
  if (!cfg.photometric_response_file.empty() || !cfg.photometric_vignette_file.empty()) {
    TANDEM_ASSIGN_OR_RETURN(PhotometricCalibration c, PhotometricCalibration::FromFiles(cfg.photometric_response_file,
                                                                                        cfg.photometric_vignette_file));
    TANDEM_RETURN_IF_ERROR(c.FitVignetteTo(cam, rectifier));
    return c;
  }
  if (cfg.photometric_gamma != 1.0 || cfg.photometric_vignette_strength > 0.0)
    return PhotometricCalibration::FromGammaAndCos4(cfg.photometric_gamma, cfg.photometric_vignette_strength, cam.width,
                                                    cam.height, cam.fx, cam.cx, cam.cy);
  return PhotometricCalibration();
}

VisualOdometry::DenseDepthProvider GroundTruthDepthProvider(std::shared_ptr<const Dataset> dataset) {
  return [dataset](const KeyframeMessage& msg) -> DepthMap {
    auto frame = dataset->Load(msg.frame_index);
    if (!frame.ok() || frame->depth.empty()) return {};
    return ScaleDepthToSparse(frame->depth, msg.sparse_depth);
  };
}

StatusOr<RunResult> RunOnDataset(std::shared_ptr<const Dataset> dataset, const RunConfig& cfg, bool dense_from_gt,
                                 size_t first, size_t last, bool progress) {
  last = std::min(last, dataset->size());
  TANDEM_ASSIGN_OR_RETURN(PhotometricCalibration calib, MakeCalibration(cfg, dataset->camera(), dataset->rectifier()));
  TANDEM_ASSIGN_OR_RETURN(std::unique_ptr<VisualOdometry> vo,
                          VisualOdometry::Create(dataset->camera(), cfg.vo, std::move(calib)));
  if (dense_from_gt) vo->SetDenseDepthProvider(GroundTruthDepthProvider(dataset));
  const auto t0 = std::chrono::steady_clock::now();
  const double period_s = 1.0 / 30.0;
  for (size_t i = first; i < last; ++i) {
    TANDEM_ASSIGN_OR_RETURN(Frame f, dataset->Load(i));
    if (cfg.vo.real_time) {
      // Play at 30 Hz (loading time included).
      const auto due = t0 + std::chrono::duration<double>(period_s * double(i - first));
      std::this_thread::sleep_until(due);
    }
    vo->AddFrame(f.gray, f.timestamp, cfg.use_exposure ? f.exposure : 0.0, i);
    if (progress && (i - first) % 50 == 49) {
      const VoStats s = vo->stats();
      const double el = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
      std::fprintf(stderr, "frame %zu: %.1f fps in, tracking %.2f ms/frame, BA %.1f ms/keyframe, %zu keyframes, %zu dropped\n",
                   i + 1, double(i + 1 - first) / el, s.tracking_ms_total / std::max<size_t>(1, s.frames_tracked),
                   s.ba_ms_total / std::max<size_t>(1, s.keyframes), s.keyframes, s.frames_dropped);
    }
  }
  vo->Finish();
  RunResult r;
  r.wall_s = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  r.frames = vo->FrameTrajectory();
  r.keyframes = vo->KeyframeTrajectory();
  r.stats = vo->stats();
  r.lost = r.stats.resets > 0 || r.frames.size() < 0.8 * double(last - first - r.stats.frames_dropped);
  return r;
}

}  // namespace tandem::vo::app
