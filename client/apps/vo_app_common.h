// Shared by tandem_vo_run and tandem_bench_vo: the YAML preset, dense depth
// from ground truth, and running the VO over a dataset.
#pragma once

#include <memory>
#include <string>

#include "tandem/common/status.h"
#include "tandem/dataset/dataset.h"
#include "tandem/vo/visual_odometry.h"

namespace tandem::vo::app {

struct RunConfig {
  VoOptions vo;
  std::string photometric_response_file, photometric_vignette_file;
  double photometric_gamma = 1.0, photometric_vignette_strength = 0.0;
  bool use_exposure = false;
};

/// Reads configs/client/vo.yaml (every key optional; unknown keys fail).
StatusOr<RunConfig> LoadRunConfig(const std::string& path);
/// The configured photometric calibration for frames of `camera`; a vignette
/// file of the raw sensor's size is remapped with `rectifier` (the
/// dataset's, when it rectifies), any other size mismatch is an error.
StatusOr<PhotometricCalibration> MakeCalibration(const RunConfig& cfg, const PinholeCamera& camera,
                                                 const Rectifier* rectifier = nullptr);

/// A provider of dense depth from the dataset's ground-truth depth, scaled
/// to VO scale by the median ratio to the keyframe's sparse depths.
VisualOdometry::DenseDepthProvider GroundTruthDepthProvider(std::shared_ptr<const Dataset> dataset);

struct RunResult {
  Trajectory frames, keyframes;
  VoStats stats;
  double wall_s = 0;
  bool lost = false;  ///< a reset happened or fewer than 80 % of the frames are tracked
};
/// Feeds frames [first, last) and finishes; prints progress when `progress`.
StatusOr<RunResult> RunOnDataset(std::shared_ptr<const Dataset> dataset, const RunConfig& cfg, bool dense_from_gt,
                                 size_t first, size_t last, bool progress);

}  // namespace tandem::vo::app
