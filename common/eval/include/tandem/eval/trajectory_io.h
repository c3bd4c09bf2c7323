// Reading trajectories in the three formats evaluation tools meet: TUM,
// EuRoC ground-truth CSV and KITTI odometry poses.
#pragma once

#include <string>

#include "tandem/common/io.h"
#include "tandem/common/status.h"

namespace tandem::eval {

enum class TrajectoryFormat {
  kAuto,      // by content: a ".csv" name -> EuRoC, 12 numbers a line -> KITTI, else TUM
  kTum,       // "timestamp tx ty tz qx qy qz qw", seconds
  kEurocCsv,  // "timestamp_ns, px, py, pz, qw, qx, qy, qz[, ...]" (EuRoC state ground truth)
  kKitti,     // 12 numbers a line: the top 3x4 of T_world_cam, row-major; no time stamps
};

const char* TrajectoryFormatName(TrajectoryFormat format);

/// A trajectory read from a file. KITTI files carry no time stamps: their
/// poses get the frame index as time stamp (0, 1, 2, ...) and
/// `has_timestamps` is false, so two KITTI files associate frame by frame.
struct LoadedTrajectory {
  Trajectory poses;
  TrajectoryFormat format = TrajectoryFormat::kTum;
  bool has_timestamps = true;
};

/// Reads `path` in `format` (or the detected one). Errors name the file and
/// the line.
StatusOr<LoadedTrajectory> ReadTrajectory(const std::string& path, TrajectoryFormat format = TrajectoryFormat::kAuto);

/// EuRoC CSV: time stamps in nanoseconds become seconds; the quaternion is
/// stored w first. Columns after the eighth (velocities, biases) are ignored.
StatusOr<Trajectory> ReadEurocCsvTrajectory(const std::string& path);

/// KITTI poses; time stamp i for line i.
StatusOr<Trajectory> ReadKittiTrajectory(const std::string& path);

}  // namespace tandem::eval
