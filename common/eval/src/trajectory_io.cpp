#include "tandem/eval/trajectory_io.h"

#include <cmath>
#include <fstream>
#include <sstream>
#include <vector>

namespace tandem::eval {
namespace {

// Splits a data line into numbers (commas, tabs and spaces separate them);
// returns false for comments and blank lines, and an error for junk.
StatusOr<bool> ParseNumbers(const std::string& path, int line_no, std::string line, std::vector<double>* values) {
  values->clear();
  for (char& c : line) {
    if (c == ',' || c == '\t' || c == '\r') c = ' ';
  }
  const size_t first = line.find_first_not_of(' ');
  if (first == std::string::npos || line[first] == '#') return false;
  std::istringstream ss(line);
  std::string token;
  while (ss >> token) {
    char* end = nullptr;
    const double v = std::strtod(token.c_str(), &end);
    if (end == token.c_str() || *end != '\0' || !std::isfinite(v)) {
      return DataLoss(path + ":" + std::to_string(line_no) + ": '" + token + "' is not a finite number");
    }
    values->push_back(v);
  }
  return true;
}

StatusOr<TrajectoryFormat> DetectFormat(const std::string& path) {
  if (path.size() >= 4 && path.compare(path.size() - 4, 4, ".csv") == 0) return TrajectoryFormat::kEurocCsv;
  std::ifstream in(path);
  if (!in) return NotFound("cannot open trajectory '" + path + "'");
  std::string line;
  int line_no = 0;
  std::vector<double> values;
  while (std::getline(in, line)) {
    ++line_no;
    TANDEM_ASSIGN_OR_RETURN(const bool is_data, ParseNumbers(path, line_no, line, &values));
    if (!is_data) continue;
    if (values.size() == 12) return TrajectoryFormat::kKitti;
    if (values.size() == 8) return TrajectoryFormat::kTum;
    return DataLoss(path + ":" + std::to_string(line_no) + ": " + std::to_string(values.size()) +
                    " numbers: neither TUM (8) nor KITTI (12)");
  }
  return DataLoss("trajectory '" + path + "' has no poses");
}

}  // namespace

const char* TrajectoryFormatName(TrajectoryFormat format) {
  switch (format) {
    case TrajectoryFormat::kAuto: return "auto";
    case TrajectoryFormat::kTum: return "tum";
    case TrajectoryFormat::kEurocCsv: return "euroc";
    case TrajectoryFormat::kKitti: return "kitti";
  }
  return "?";
}

StatusOr<Trajectory> ReadEurocCsvTrajectory(const std::string& path) {
  std::ifstream in(path);
  if (!in) return NotFound("cannot open trajectory '" + path + "'");
  Trajectory traj;
  std::string line;
  int line_no = 0;
  std::vector<double> v;
  while (std::getline(in, line)) {
    ++line_no;
    TANDEM_ASSIGN_OR_RETURN(const bool is_data, ParseNumbers(path, line_no, line, &v));
    if (!is_data) continue;
    if (v.size() < 8) {
      return DataLoss(path + ":" + std::to_string(line_no) +
                      ": expected at least 8 values 'timestamp_ns, px, py, pz, qw, qx, qy, qz'");
    }
    const Eigen::Quaterniond q(v[4], v[5], v[6], v[7]);
    if (std::abs(q.norm() - 1.0) > 1e-2) {
      return DataLoss(path + ":" + std::to_string(line_no) + ": non-unit quaternion (|q| = " +
                      std::to_string(q.norm()) + ")");
    }
    traj.push_back({v[0] * 1e-9, SE3(q, Vec3(v[1], v[2], v[3]))});
  }
  if (in.bad()) return DataLoss("error reading '" + path + "'");
  return traj;
}

StatusOr<Trajectory> ReadKittiTrajectory(const std::string& path) {
  std::ifstream in(path);
  if (!in) return NotFound("cannot open trajectory '" + path + "'");
  Trajectory traj;
  std::string line;
  int line_no = 0;
  std::vector<double> v;
  while (std::getline(in, line)) {
    ++line_no;
    TANDEM_ASSIGN_OR_RETURN(const bool is_data, ParseNumbers(path, line_no, line, &v));
    if (!is_data) continue;
    if (v.size() != 12) {
      return DataLoss(path + ":" + std::to_string(line_no) + ": expected 12 numbers (3x4 pose), got " +
                      std::to_string(v.size()));
    }
    Mat4 T = Mat4::Identity();
    for (int r = 0; r < 3; ++r) {
      for (int c = 0; c < 4; ++c) T(r, c) = v[size_t(4 * r + c)];
    }
    traj.push_back({double(traj.size()), SE3(T)});
  }
  if (in.bad()) return DataLoss("error reading '" + path + "'");
  return traj;
}

StatusOr<LoadedTrajectory> ReadTrajectory(const std::string& path, TrajectoryFormat format) {
  if (format == TrajectoryFormat::kAuto) {
    TANDEM_ASSIGN_OR_RETURN(format, DetectFormat(path));
  }
  LoadedTrajectory out;
  out.format = format;
  switch (format) {
    case TrajectoryFormat::kTum: {
      TANDEM_ASSIGN_OR_RETURN(out.poses, ReadTumTrajectory(path));
      break;
    }
    case TrajectoryFormat::kEurocCsv: {
      TANDEM_ASSIGN_OR_RETURN(out.poses, ReadEurocCsvTrajectory(path));
      break;
    }
    case TrajectoryFormat::kKitti: {
      TANDEM_ASSIGN_OR_RETURN(out.poses, ReadKittiTrajectory(path));
      out.has_timestamps = false;
      break;
    }
    case TrajectoryFormat::kAuto: return Internal("unreachable");
  }
  if (out.poses.empty()) return DataLoss("trajectory '" + path + "' has no poses");
  return out;
}

}  // namespace tandem::eval
