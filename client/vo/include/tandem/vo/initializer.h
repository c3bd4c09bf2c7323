// Monocular initialisation by two-view geometry: corners of the first frame
// are tracked (KLT) into later frames until the parallax left after
// removing the rotation is large enough; then the essential matrix gives
// the relative pose, the inlier corners are triangulated, and the scale is
// fixed so that their median depth is 1; the frames in between get their
// poses from their tracked corners (PnP). Too little or purely rotational
// motion is reported and the caller restarts from a later frame.
#pragma once

#include <memory>
#include <string>
#include <vector>

#include "tandem/common/camera.h"
#include "tandem/common/geometry.h"
#include "tandem/common/image.h"
#include "tandem/common/status.h"

namespace tandem::vo {

struct InitializerOptions {
  int num_features = 500;          ///< corners detected in the first frame
  double min_parallax_px = 18.0;   ///< median de-rotated flow needed (px at 640x480)
  int max_frames = 45;             ///< frames tried before restarting from a later first frame
  double min_inlier_ratio = 0.5;   ///< share of the essential-matrix inliers in front of both cameras
  int min_points = 60;             ///< triangulated inliers needed
  Status Validate() const;
};

struct InitializerResult {
  SE3 T_cur_first;  ///< relative pose, median depth of the points in the first frame = 1
  struct Point {
    float u, v;   ///< pixel in the first frame
    float depth;  ///< z-depth in the first frame (scaled)
  };
  std::vector<Point> points;
  /// Poses of the frames between the first and the current one, in the
  /// order given (T_frame_first, same scale), from their tracked corners and
  /// the triangulated points (PnP); identity where PnP found none.
  std::vector<SE3> T_intermediate_first;
};

class Initializer {
 public:
  enum class State { kCollecting, kSucceeded, kFailed };
  Initializer(const PinholeCamera& camera, const InitializerOptions& options);
  ~Initializer();

  /// Starts over with `first` as the first frame.
  void Reset(const ImageF& first);
  /// Tries the next frame. kSucceeded fills `result`; kFailed says why in
  /// `message` (the caller resets with a later frame); kCollecting waits.
  State AddFrame(const ImageF& frame, InitializerResult* result, std::string* message);
  int frames_tried() const { return frames_tried_; }

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
  int frames_tried_ = 0;
};

}  // namespace tandem::vo
