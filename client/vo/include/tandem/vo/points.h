// Point management (DSO sec. 2.3 and 3.2): gradient-based candidate
// selection with a region-adaptive threshold, the 8-pixel residual pattern,
// and immature points whose inverse depth interval shrinks by epipolar
// search in later frames until they are activated for the bundle adjustment.
#pragma once

#include <array>
#include <cstdint>
#include <vector>

#include "tandem/common/geometry.h"
#include "tandem/common/status.h"
#include "tandem/vo/frame_pyramid.h"
#include "tandem/vo/photometric.h"

namespace tandem::vo {

/// DSO's residual pattern 8: offsets (px) around the point.
constexpr int kPatternSize = 8;
constexpr std::array<std::array<int, 2>, kPatternSize> kPattern{
    {{0, -2}, {-1, -1}, {1, -1}, {-2, 0}, {0, 0}, {2, 0}, {-1, 1}, {0, 2}}};

struct PointSelectorOptions {
  int target_points = 1500;           ///< candidates per keyframe
  int region_size_px = 32;            ///< blocks of the adaptive threshold
  double gradient_threshold_add = 7;  ///< threshold = block median |grad| + this (DSO: 7)
  double second_pass_factor = 0.5;    ///< threshold factor of the coarser second pass
  Status Validate() const;
};

/// Pixel positions (level 0) of point candidates: in cells of an adaptive
/// size the pixel of largest gradient above the region's threshold; cells
/// with none get a second chance at twice the cell size and a lower
/// threshold. The cell size adapts to reach about `target_points`.
std::vector<Eigen::Vector2f> SelectPoints(const FramePyramid& frame, const PointSelectorOptions& options);

struct TracerOptions {
  double max_search_px = 30.0;       ///< longest epipolar segment searched (DSO: 0.027 (w+h))
  double huber_threshold = 9.0;      ///< per pattern pixel
  double max_energy = 12.0 * 12.0 * kPatternSize;  ///< best match above this: outlier
  double min_quality = 3.0;          ///< second best / best energy for a good trace
  double max_interval_px = 8.0;      ///< activation needs a search interval below this
  double min_epipolar_length_px = 1.5; ///< shorter segments are skipped (no information)
  Status Validate() const;
};

enum class TraceStatus : uint8_t { kUninitialized, kGood, kOutOfBounds, kOutlier, kSkipped, kBadCondition };

/// A point with an inverse-depth interval, hosted in a keyframe.
struct ImmaturePoint {
  float u = 0, v = 0;                   ///< host pixel (level 0)
  std::array<float, kPatternSize> color{};   ///< host intensities of the pattern
  std::array<float, kPatternSize> weight{};  ///< gradient-dependent pattern weights
  Eigen::Matrix2f gradient_structure = Eigen::Matrix2f::Zero();  ///< sum g g^T over the pattern
  float idepth_min = 0.0f;
  float idepth_max = -1.0f;  ///< < 0: unbounded
  float quality = 0.0f;
  float interval_px = 1e9f;  ///< last search interval length
  TraceStatus status = TraceStatus::kUninitialized;
  int num_good_traces = 0;

  /// Copies the pattern from the host image; false when too close to the border.
  bool Init(const FramePyramid& host, float u, float v);
  bool CanActivate(const TracerOptions& o) const {
    return idepth_max >= 0 && status == TraceStatus::kGood && quality >= o.min_quality &&
           interval_px < o.max_interval_px && num_good_traces >= 1;
  }
  float idepth() const { return 0.5f * (idepth_min + std::max(idepth_min, idepth_max)); }
};

/// One epipolar search of `point` in `frame`: T_frame_host maps host to
/// frame coordinates; `transfer` maps host to frame intensities. Updates the
/// interval, quality and status.
TraceStatus TracePoint(ImmaturePoint* point, const PinholeCamera& camera, const FramePyramid& frame,
                       const SE3& T_frame_host, const AffineTransfer& transfer, const TracerOptions& options);

}  // namespace tandem::vo
