// Smooth hand-held camera trajectories through a generated scene.
#pragma once

#include <cstdint>
#include <vector>

#include "tandem/common/geometry.h"
#include "tandem/common/io.h"
#include "tandem/common/status.h"
#include "tandem/render/scene.h"

namespace tandem::render {

/// Trajectory parameters.
struct TrajectoryOptions {
  int num_frames = 300;          ///< poses to generate, >= 1
  double fps = 30.0;             ///< frame rate (Hz); timestamps are index / fps
  double speed_mps = 0.45;       ///< mean camera speed (m/s) before speed_scale
  double speed_scale = 1.0;      ///< multiplies speed_mps (and the rotation rates)
  double max_roll_deg = 3.0;     ///< amplitude of the slow roll jitter
  double clearance_m = 0.3;      ///< minimum distance from the camera centre to any surface
  int max_attempts = 20;         ///< redraws (new phases) before giving up
  Status Validate() const;
};

/// Draws camera poses T_world_cam (camera x right, y down, z forward):
/// the centre moves along the scene's CameraRegion band (an ellipse plus a
/// slow radial and vertical wobble, all sums of low-frequency sinusoids, so
/// velocity and acceleration are smooth and bounded); the camera looks at a
/// smoothly moving target across the room, with a small roll. The centre
/// always moves (never pure rotation). Every pose is checked to keep
/// `clearance_m` from all surfaces; fails if no draw satisfies that.
StatusOr<std::vector<SE3>> GenerateTrajectory(const Scene& scene, const TrajectoryOptions& options, uint64_t seed);

/// Poses with timestamps index / fps.
Trajectory ToStamped(const std::vector<SE3>& poses, double fps);

}  // namespace tandem::render
