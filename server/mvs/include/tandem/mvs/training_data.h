// Training windows for CVA-MVSNet, rendered on the fly by the project's
// renderer: a procedural room (its seed varies geometry, materials and
// lights), a hand-held trajectory through it, keyframes picked along the
// trajectory the way a VO window would (a new keyframe once the camera has
// moved a baseline from the last one or turned too far), optional
// photometric effects (exposure changes, vignetting, response curve, noise,
// motion blur), the ground-truth depth of the reference view and the depth
// range of TANDEM's rule (min 0.01, max a factor above the reference's
// largest depth, as "1.5x the previous prediction" gives at run time).
//
// Window i is a pure function of (options, seed, i): training resumes
// exactly from a step number, and held-out windows are those of another seed.
#pragma once

#include <cstdint>
#include <memory>

#include "tandem/common/image.h"
#include "tandem/common/status.h"
#include "tandem/mvs/cva_mvsnet.h"

namespace tandem::mvs {

struct TrainingDataOptions {
  int width = 640, height = 480;  ///< image size, both divisible by 32
  int num_views = 7;              ///< keyframes per window; reference = second-newest
  int windows_per_scene = 4;      ///< consecutive windows drawn from one room before the next
  int trajectory_frames = 300;    ///< frames of each room's trajectory (30 fps)
  /// Keyframe spacing: each window draws a baseline uniformly in
  /// [min, max] (metres); a frame becomes a keyframe once the camera centre
  /// is that far from the last keyframe's or it turned more than
  /// max_keyframe_rotation_deg.
  double min_baseline_m = 0.06, max_baseline_m = 0.2;
  double max_keyframe_rotation_deg = 12.0;
  /// Share of windows rendered with photometric effects (the renderer's
  /// preset, its noise and blur strength varied per window); others clean.
  double photometric_probability = 0.5;
  /// depth_max = factor * (largest ground-truth depth of the reference),
  /// factor uniform in [min, max]; depth_min = 0.01.
  double depth_max_factor_min = 1.2, depth_max_factor_max = 2.0;
  Status Validate() const;  ///< names the field
};

struct TrainingWindow {
  MvsWindow window;         ///< images, poses, camera, depth range (reference = second-newest)
  DepthMap depth;           ///< ground-truth depth of the reference view, 0 = none
  uint64_t scene_seed = 0;  ///< the room
  int first_frame = 0, last_frame = 0;  ///< of the room's trajectory
  bool photometric = false;
};

/// Draws windows; thread-safe (a small cache of the last room is shared).
class TrainingWindowSource {
 public:
  /// Options are assumed valid (Validate()).
  TrainingWindowSource(const TrainingDataOptions& options, uint64_t seed);
  ~TrainingWindowSource();
  TrainingWindowSource(const TrainingWindowSource&) = delete;
  TrainingWindowSource& operator=(const TrainingWindowSource&) = delete;

  StatusOr<TrainingWindow> Window(uint64_t index) const;
  const TrainingDataOptions& options() const { return options_; }
  uint64_t seed() const { return seed_; }

 private:
  struct SceneCache;
  TrainingDataOptions options_;
  uint64_t seed_;
  std::unique_ptr<SceneCache> cache_;
};

}  // namespace tandem::mvs
