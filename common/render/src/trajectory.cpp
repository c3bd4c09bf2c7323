#include "tandem/render/trajectory.h"

#include <cmath>
#include <string>

#include "tandem/render/random.h"

namespace tandem::render {
namespace {

constexpr double kTwoPi = 6.283185307179586;

// a sin(2 pi f t + phase)
struct Wave {
  double amplitude = 0, frequency_hz = 0, phase = 0;
  double operator()(double t) const { return amplitude * std::sin(kTwoPi * frequency_hz * t + phase); }
};

Wave RandomWave(Rng* rng, double amplitude, double min_hz, double max_hz) {
  Wave w;
  w.amplitude = amplitude;
  w.frequency_hz = rng->Uniform(min_hz, max_hz);
  w.phase = rng->Uniform(0.0, kTwoPi);
  return w;
}

SE3 LookAt(const Vec3& position, const Vec3& target, double roll) {
  const Vec3 z = (target - position).normalized();
  const Vec3 x = z.cross(Vec3::UnitZ()).normalized();
  const Vec3 y = z.cross(x);
  Mat3 R;
  R.col(0) = x;
  R.col(1) = y;
  R.col(2) = z;
  return SE3(Mat3(R * Eigen::AngleAxisd(roll, Vec3::UnitZ()).toRotationMatrix()), position);
}

}  // namespace

Status TrajectoryOptions::Validate() const {
  if (num_frames < 1 || num_frames > 1000000) return InvalidArgument("TrajectoryOptions.num_frames: must lie in [1, 1e6]");
  if (!(fps > 0.0 && fps <= 1000.0)) return InvalidArgument("TrajectoryOptions.fps: must lie in (0, 1000]");
  if (!(speed_mps > 0.01 && speed_mps <= 5.0)) return InvalidArgument("TrajectoryOptions.speed_mps: must lie in (0.01, 5]");
  if (!(speed_scale > 0.0 && speed_scale <= 10.0)) {
    return InvalidArgument("TrajectoryOptions.speed_scale: must lie in (0, 10]");
  }
  if (!(max_roll_deg >= 0.0 && max_roll_deg <= 45.0)) {
    return InvalidArgument("TrajectoryOptions.max_roll_deg: must lie in [0, 45]");
  }
  if (!(clearance_m >= 0.0 && clearance_m <= 1.0)) return InvalidArgument("TrajectoryOptions.clearance_m: must lie in [0, 1]");
  if (max_attempts < 1 || max_attempts > 1000) return InvalidArgument("TrajectoryOptions.max_attempts: must lie in [1, 1000]");
  return Status::Ok();
}

StatusOr<std::vector<SE3>> GenerateTrajectory(const Scene& scene, const TrajectoryOptions& options, uint64_t seed) {
  TANDEM_RETURN_IF_ERROR(options.Validate());
  const CameraRegion& region = scene.camera_region();
  const double speed = options.speed_mps * options.speed_scale;
  const double rate = options.speed_scale;  // wobble frequencies scale with speed
  const double mean_radius = 0.5 * (region.semi_axes_m.x() + region.semi_axes_m.y());
  const double omega = speed / mean_radius;
  const double min_step_m = 0.2 * speed / options.fps;
  std::string last_failure;
  for (int attempt = 0; attempt < options.max_attempts; ++attempt) {
    Rng rng(MixSeed(seed, 0x7A0000 + uint64_t(attempt)));
    const double direction = rng.Bernoulli(0.5) ? 1.0 : -1.0;
    const double theta0 = rng.Uniform(0.0, kTwoPi);
    // Angular wobble: its rate stays below 30% of omega, so theta is monotone.
    Wave theta_wave = RandomWave(&rng, 0.0, 0.05 * rate, 0.12 * rate);
    theta_wave.amplitude = 0.3 * omega / (kTwoPi * theta_wave.frequency_hz);
    const double w = region.half_width_m;
    const Wave radial1 = RandomWave(&rng, 0.6 * w, 0.05 * rate, 0.2 * rate);
    const Wave radial2 = RandomWave(&rng, 0.4 * w, 0.05 * rate, 0.2 * rate);
    const double z_mid = 0.5 * (region.min_height_m + region.max_height_m);
    const double z_amp = 0.5 * (region.max_height_m - region.min_height_m);
    const Wave height1 = RandomWave(&rng, 0.6 * z_amp, 0.04 * rate, 0.15 * rate);
    const Wave height2 = RandomWave(&rng, 0.4 * z_amp, 0.04 * rate, 0.15 * rate);
    const double look_amp = 0.35 * std::min(region.semi_axes_m.x(), region.semi_axes_m.y());
    const Wave look_x = RandomWave(&rng, look_amp, 0.03 * rate, 0.1 * rate);
    const Wave look_y = RandomWave(&rng, look_amp, 0.03 * rate, 0.1 * rate);
    const Wave look_z = RandomWave(&rng, 0.25, 0.03 * rate, 0.1 * rate);
    const Wave roll = RandomWave(&rng, options.max_roll_deg * kTwoPi / 360.0, 0.05 * rate, 0.2 * rate);

    std::vector<SE3> poses;
    poses.reserve(size_t(options.num_frames));
    bool ok = true;
    for (int i = 0; i < options.num_frames && ok; ++i) {
      const double t = i / options.fps;
      const double theta = theta0 + direction * (omega * t + theta_wave(t));
      const double s = radial1(t) + radial2(t);
      const Vec3 position(region.center.x() + (region.semi_axes_m.x() + s) * std::cos(theta),
                          region.center.y() + (region.semi_axes_m.y() + s) * std::sin(theta),
                          z_mid + height1(t) + height2(t));
      // Look across the room: past the centre, opposite the camera.
      const Eigen::Vector2d across = region.center - 0.6 * (position.head<2>() - region.center);
      const Vec3 target(across.x() + look_x(t), across.y() + look_y(t), 0.85 + look_z(t));
      const SE3 pose = LookAt(position, target, roll(t));
      const double clearance = scene.Clearance(position);
      if (clearance < options.clearance_m) {
        last_failure = "frame " + std::to_string(i) + " is " + std::to_string(clearance) + " m from a surface";
        ok = false;
      } else if (!poses.empty() && (position - poses.back().translation()).norm() < min_step_m) {
        last_failure = "frame " + std::to_string(i) + " barely translates";
        ok = false;
      }
      poses.push_back(pose);
    }
    if (ok) return poses;
  }
  return FailedPrecondition("GenerateTrajectory: no trajectory with clearance " + std::to_string(options.clearance_m) +
                            " m after " + std::to_string(options.max_attempts) + " attempts (last: " + last_failure +
                            ")");
}

Trajectory ToStamped(const std::vector<SE3>& poses, double fps) {
  Trajectory out;
  out.reserve(poses.size());
  for (size_t i = 0; i < poses.size(); ++i) out.push_back({double(i) / fps, poses[i]});
  return out;
}

}  // namespace tandem::render
