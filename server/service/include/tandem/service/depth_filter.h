// Outlier rejection for predicted depth before TSDF fusion: multi-view
// geometric consistency (the depth-map fusion rule of MVSNet / CasMVSNet,
// Gipuma), applied across keyframe windows.
//
// CVA-MVSNet predicts depth for one reference keyframe per window. Its
// errors are large where the cost volume is ambiguous (weak texture,
// occlusions, the image border, a wide first depth range), and there they
// differ from one reference to the next; a TSDF fed such depth grows
// surfaces in free space ("floaters") and thick, layered walls. A pixel of a
// new prediction is kept only if, back-projected and reprojected into at
// least `min_consistent_views` of the last `num_views` predictions of this
// session (their depth maps at the network size, at their keyframes' latest
// poses), its z-depth there agrees with the stored depth within
// `max_relative_difference` (relative to the stored depth). A prediction
// with fewer earlier ones than `min_consistent_views` keeps no pixel (the
// first reference is never fused unchecked); every prediction is
// remembered unfiltered, so it can confirm later ones. The session
// (session.h, Recheck) checks a reference's unconfirmed pixels once more
// against the next prediction and fuses those it confirms then, so
// surfaces entering the view, and the first reference, are not lost.
//
// Measured on the demo sequence (CPU weights at 160x128, seed 1, 90 frames,
// 2 views, 1 needed, 2 %): 60 % of the predicted pixels fused (45 % without
// the second check), their abs-rel 0.067 against 0.095 for all pixels, d1
// 95.5 % against 90.2 %; mesh accuracy 42.3 -> 15.9 cm (floaters and
// layered walls gone), completion ratio (5 cm) 31.5 -> 18.1 %.
// The stage-3 confidence of the network does not separate these pixels (99 %
// of them have confidence >= 0.95 with 4 planes at stage 3), so the
// confidence mask alone keeps them.
#pragma once

#include <cstddef>
#include <cstdint>
#include <deque>
#include <functional>
#include <optional>

#include "tandem/common/camera.h"
#include "tandem/common/geometry.h"
#include "tandem/common/image.h"
#include "tandem/common/status.h"

namespace tandem::service {

struct DepthConsistencyOptions {
  /// Earlier predictions kept and checked against; 0 = filter off.
  int num_views = 2;
  /// Agreeing earlier predictions a pixel needs, in [1, num_views].
  int min_consistent_views = 1;
  /// |z_reprojected - z_stored| <= this x z_stored counts as agreeing.
  double max_relative_difference = 0.02;
  Status Validate() const;  ///< names the field (map.consistency_*)
};

struct DepthFilterStats {
  size_t input_pixels = 0;  ///< with depth before the filter
  size_t kept_pixels = 0;
  size_t views_checked = 0; ///< earlier predictions used
};

/// One session's filter (not thread-safe; a session calls it from its lane).
class DepthConsistencyFilter {
 public:
  explicit DepthConsistencyFilter(const DepthConsistencyOptions& options = {}) : options_(options) {}
  const DepthConsistencyOptions& options() const { return options_; }
  bool enabled() const { return options_.num_views > 0; }

  /// The latest pose of a remembered keyframe (a window member's refined
  /// pose), or nullopt to use the pose it was remembered with.
  using PoseLookup = std::function<std::optional<SE3>(uint64_t keyframe_id)>;

  /// Zeroes the pixels of `depth` (keyframe `keyframe_id`'s z-depth in
  /// `camera` at `T_world_cam`, 0 = none) that fewer than
  /// min_consistent_views remembered predictions of other keyframes
  /// confirm. A no-op when disabled.
  DepthFilterStats Apply(uint64_t keyframe_id, DepthMap* depth, const PinholeCamera& camera, const SE3& T_world_cam,
                         const PoseLookup& latest_pose = nullptr) const;
  /// Keeps `depth` (unfiltered) as the newest prediction, dropping the
  /// oldest beyond num_views. A keyframe remembered again replaces its entry.
  void Remember(uint64_t keyframe_id, const DepthMap& depth, const PinholeCamera& camera, const SE3& T_world_cam);
  size_t num_remembered() const { return views_.size(); }

 private:
  struct View {
    uint64_t keyframe_id = 0;
    DepthMap depth;
    PinholeCamera camera;
    SE3 T_world_cam;
  };
  DepthConsistencyOptions options_;
  std::deque<View> views_;  // oldest first
};

}  // namespace tandem::service
