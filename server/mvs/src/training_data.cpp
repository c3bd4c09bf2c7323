#include "tandem/mvs/training_data.h"

#include <algorithm>
#include <cmath>
#include <mutex>
#include <string>

#include "tandem/render/photometric.h"
#include "tandem/render/random.h"
#include "tandem/render/renderer.h"
#include "tandem/render/scene.h"
#include "tandem/render/trajectory.h"

namespace tandem::mvs {
namespace {

constexpr double kFps = 30.0;
constexpr int kSceneRetries = 8;  // rooms whose trajectory cannot be drawn are replaced

// Independent seed streams of one data seed.
enum Stream : uint64_t { kSceneStream = 1, kWindowStream = 2, kPhotometricStream = 3 };

double RotationAngleDeg(const SE3& a, const SE3& b) {
  const Eigen::Matrix3d R = a.rotation().transpose() * b.rotation();
  const double c = std::clamp((R.trace() - 1.0) / 2.0, -1.0, 1.0);
  return std::acos(c) * 180.0 / M_PI;
}

}  // namespace

Status TrainingDataOptions::Validate() const {
  if (width <= 0 || height <= 0 || width % kImageSizeMultiple != 0 || height % kImageSizeMultiple != 0) {
    return InvalidArgument("width x height = " + std::to_string(width) + "x" + std::to_string(height) +
                           ": both must be positive multiples of 32");
  }
  if (num_views < 2) return InvalidArgument("num_views = " + std::to_string(num_views) + ": needs at least 2");
  if (windows_per_scene < 1) return InvalidArgument("windows_per_scene must be >= 1");
  if (trajectory_frames < num_views * 2) {
    return InvalidArgument("trajectory_frames = " + std::to_string(trajectory_frames) + ": too short for the window");
  }
  if (!(min_baseline_m > 0.0) || !(max_baseline_m >= min_baseline_m)) {
    return InvalidArgument("baselines: needs 0 < min_baseline_m <= max_baseline_m");
  }
  if (!(max_keyframe_rotation_deg > 0.0)) return InvalidArgument("max_keyframe_rotation_deg must be positive");
  if (!(photometric_probability >= 0.0 && photometric_probability <= 1.0)) {
    return InvalidArgument("photometric_probability must be in [0, 1]");
  }
  if (!(depth_max_factor_min > 1.0) || !(depth_max_factor_max >= depth_max_factor_min)) {
    return InvalidArgument("depth_max_factor: needs 1 < min <= max");
  }
  return Status::Ok();
}

struct TrainingWindowSource::SceneCache {
  std::mutex mutex;
  uint64_t scene_index = ~0ull;
  std::shared_ptr<const render::Scene> scene;
  std::shared_ptr<const std::vector<SE3>> trajectory;
  uint64_t scene_seed = 0;
};

TrainingWindowSource::TrainingWindowSource(const TrainingDataOptions& options, uint64_t seed)
    : options_(options), seed_(seed), cache_(std::make_unique<SceneCache>()) {}
TrainingWindowSource::~TrainingWindowSource() = default;

StatusOr<TrainingWindow> TrainingWindowSource::Window(uint64_t index) const {
  TANDEM_RETURN_IF_ERROR(options_.Validate());
  const uint64_t scene_index = index / uint64_t(options_.windows_per_scene);
  std::shared_ptr<const render::Scene> scene;
  std::shared_ptr<const std::vector<SE3>> trajectory;
  uint64_t scene_seed = 0;
  {
    std::lock_guard<std::mutex> lock(cache_->mutex);
    if (cache_->scene_index == scene_index) {
      scene = cache_->scene;
      trajectory = cache_->trajectory;
      scene_seed = cache_->scene_seed;
    }
  }
  if (!scene) {
    render::TrajectoryOptions topt;
    topt.num_frames = options_.trajectory_frames;
    topt.fps = kFps;
    Status last_error;
    for (int attempt = 0; attempt < kSceneRetries && !scene; ++attempt) {
      scene_seed = render::MixSeed(render::MixSeed(seed_, kSceneStream), scene_index * kSceneRetries + uint64_t(attempt));
      auto generated = render::GenerateScene({}, scene_seed);
      if (!generated.ok()) return generated.status();
      auto s = std::make_shared<const render::Scene>(std::move(*generated));
      auto poses = render::GenerateTrajectory(*s, topt, scene_seed);
      if (!poses.ok()) {
        last_error = poses.status();
        continue;
      }
      scene = std::move(s);
      trajectory = std::make_shared<const std::vector<SE3>>(std::move(*poses));
    }
    if (!scene) return Internal("no trajectory could be drawn for room " + std::to_string(scene_index) + ": " + last_error.message());
    std::lock_guard<std::mutex> lock(cache_->mutex);
    cache_->scene_index = scene_index;
    cache_->scene = scene;
    cache_->trajectory = trajectory;
    cache_->scene_seed = scene_seed;
  }

  // Keyframes: walk the trajectory from a random start; a frame becomes a
  // keyframe once it is a baseline away from (or turned from) the last one.
  render::Rng rng(render::MixSeed(render::MixSeed(seed_, kWindowStream), index));
  const double baseline = rng.Uniform(options_.min_baseline_m, options_.max_baseline_m);
  const std::vector<SE3>& poses = *trajectory;
  std::vector<int> keyframes;
  for (int attempt = 0; attempt < 4 && int(keyframes.size()) < options_.num_views; ++attempt) {
    const double shrink = std::pow(0.6, attempt);  // a slow stretch of trajectory: smaller baselines
    const int start = rng.UniformInt(0, int(poses.size()) / 2);
    keyframes = {start};
    for (int f = start + 1; f < int(poses.size()) && int(keyframes.size()) < options_.num_views; ++f) {
      const SE3& last = poses[size_t(keyframes.back())];
      if ((poses[size_t(f)].translation() - last.translation()).norm() >= baseline * shrink ||
          RotationAngleDeg(last, poses[size_t(f)]) >= options_.max_keyframe_rotation_deg) {
        keyframes.push_back(f);
      }
    }
  }
  if (int(keyframes.size()) < options_.num_views) {
    // A trajectory too slow for the baseline: evenly spaced frames instead
    // (still deterministic), so a training run never stops on a window.
    const int spacing = std::max(1, std::min(10, (int(poses.size()) - 1) / (options_.num_views - 1)));
    keyframes.clear();
    for (int v = 0; v < options_.num_views; ++v) keyframes.push_back(v * spacing);
  }

  TrainingWindow out;
  out.scene_seed = scene_seed;
  out.first_frame = keyframes.front();
  out.last_frame = keyframes.back();
  MvsWindow& w = out.window;
  w.camera = render::DefaultCamera().Resized(options_.width, options_.height);
  render::Renderer renderer(*scene, w.camera);

  render::PhotometricOptions photometric;  // clean
  out.photometric = rng.Bernoulli(options_.photometric_probability);
  if (out.photometric) {
    photometric = render::PhotometricPreset();
    photometric.noise_sigma *= rng.Uniform(0.0, 1.5);
    photometric.vignetting_strength *= rng.Uniform(0.0, 1.5);
    photometric.exposure_log_amplitude *= rng.Uniform(0.5, 2.0);
    if (rng.Bernoulli(0.5)) photometric.motion_blur_samples = 1;
  }
  const uint64_t photometric_seed = render::MixSeed(render::MixSeed(seed_, kPhotometricStream), index);
  const std::vector<double> gains =
      render::GenerateExposureGains(photometric, int(poses.size()), kFps, photometric_seed);
  const int reference = options_.num_views - 2;
  for (int v = 0; v < options_.num_views; ++v) {
    const int f = keyframes[size_t(v)];
    const SE3& T = poses[size_t(f)];
    const render::PhotometricParams params = render::FrameParams(photometric, gains[size_t(f)], photometric_seed, f);
    render::RenderedFrame frame = photometric.HasMotionBlur()
                                      ? renderer.RenderBlurred(T, render::ShutterPoses(poses, f, photometric), params)
                                      : renderer.Render(T, params);
    w.images.push_back(std::move(frame.rgb));
    w.T_world_cam.push_back(T);
    if (v == reference) out.depth = std::move(frame.depth);
  }
  float max_depth = 0.0f;
  for (float d : out.depth.pixels()) {
    if (std::isfinite(d)) max_depth = std::max(max_depth, d);
  }
  if (!(max_depth > 0.1f)) {
    return Internal("window " + std::to_string(index) + ": the reference view sees nothing");
  }
  w.reference_index = reference;
  w.depth_min_m = 0.01;
  w.depth_max_m = double(max_depth) * rng.Uniform(options_.depth_max_factor_min, options_.depth_max_factor_max);
  return out;
}

}  // namespace tandem::mvs
