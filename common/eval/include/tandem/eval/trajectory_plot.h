// A top-view plot of an estimated trajectory over its ground truth, as an
// RGB image (write it with WritePng). The view plane is spanned by the two
// world axes along which the ground truth extends most (e.g. x-y for a
// ground robot in a z-up world, x-z for a y-down camera world), with equal
// scale on both axes, metric tick labels, a legend and a title.
#pragma once

#include <string>

#include "tandem/common/image.h"
#include "tandem/common/io.h"
#include "tandem/common/status.h"

namespace tandem::eval {

constexpr Rgb8 kPlotReferenceColor{31, 119, 180};  // blue
constexpr Rgb8 kPlotEstimateColor{214, 39, 40};    // red

struct TrajectoryPlotOptions {
  int width = 1000;
  int height = 800;
  /// E.g. "ATE RMSE 0.0135 m (sim3, 785 poses)"; drawn above the plot.
  std::string title;
  std::string reference_label = "ground truth";
  std::string estimate_label = "estimate (aligned)";

  Status Validate() const;  // sizes at least 200 x 150
};

/// Draws both trajectories (the estimate already aligned to the reference
/// frame). Fails on an empty reference or bad options.
StatusOr<ImageRgb> PlotTrajectories(const Trajectory& reference, const Trajectory& estimate_aligned,
                                    const TrajectoryPlotOptions& options = {});

}  // namespace tandem::eval
