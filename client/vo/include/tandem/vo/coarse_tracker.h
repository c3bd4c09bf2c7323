// The front-end: direct image alignment of a new frame against the newest
// keyframe (DSO's coarse tracker, TPAMI 2018 sec. 3.1), coarse to fine over
// an image pyramid, estimating the relative pose (SE(3)) and an affine
// brightness transfer by Levenberg-Marquardt on Huber-weighted photometric
// residuals.
//
// The keyframe's depth comes from a DepthBuffer: sparse VO depth where
// available, a dense depth map from outside (the server's TSDF ray-cast in
// the keyframe's frame and VO scale) elsewhere. Which of the two the
// buffer uses is the DepthMode (TANDEM, Koestler et al. CoRL 2021).
#pragma once

#include <cstdint>
#include <string>
#include <vector>

#include "tandem/common/geometry.h"
#include "tandem/common/image.h"
#include "tandem/common/status.h"
#include "tandem/vo/frame_pyramid.h"
#include "tandem/vo/photometric.h"

namespace tandem::vo {

/// Where the tracker's keyframe depth comes from.
enum class DepthMode {
  kSparse,    ///< sparse VO depth only (DSO)
  kCombined,  ///< sparse VO depth first, dense depth elsewhere (TANDEM)
  kDense,     ///< the dense depth map only
};
const char* DepthModeName(DepthMode mode);
StatusOr<DepthMode> ParseDepthMode(const std::string& name);

/// Level-0 depth of a keyframe, with the origin of each pixel.
struct DepthBuffer {
  DepthMap depth;     ///< z-depth (VO scale); 0 = none
  ImageU8 is_sparse;  ///< 1 where the depth came from sparse VO points
};

/// Dense pixels within this many pixels of a depth discontinuity (a
/// relative depth step above kDenseEdgeRelStep, or a pixel without depth)
/// are not used: the image there mixes two surfaces.
constexpr int kDenseEdgeRadiusPx = 2;
constexpr float kDenseEdgeRelStep = 0.03f;

/// Sparse point depths (keyframe pixels and z-depth, VO scale), each
/// dilated to its empty 3x3 neighbours, combined with `dense` (may be empty;
/// ignored unless width x height) following `mode`. Combined: a point's own
/// pixel keeps the sparse value, the dense value fills every other pixel it
/// covers, and dilated sparse values fill what remains. Dense pixels near
/// depth discontinuities and holes are left out (kDenseEdgeRadiusPx).
struct SparseDepthPoint {
  float u, v, depth;
};
DepthBuffer MakeDepthBuffer(int width, int height, const std::vector<SparseDepthPoint>& sparse,
                            const DepthMap& dense, DepthMode mode);

/// `depth` (any scale, e.g. metric ground truth) rescaled to VO scale by the
/// median ratio to `sparse` (VO-scale depths at the same pixels); empty when
/// fewer than `min_matches` pixels overlap.
DepthMap ScaleDepthToSparse(const DepthMap& depth, const std::vector<SparseDepthPoint>& sparse, int min_matches = 20);

struct TrackerOptions {
  static constexpr int kDefaultLevels = 5;
  int pyramid_levels = kDefaultLevels;  ///< pyramid levels used (640x480 -> 40x30 at 5)
  /// Cap of reference pixels per level. The pixels come from the union of
  /// all pixels with depth (sparse, dilated sparse, dense: the source does
  /// not matter), those with |grad| >= min_dense_gradient, thinned over the
  /// cap by the strongest gradient per image cell.
  int max_points_per_level = 3000;
  /// |grad| every reference pixel needs (intensity/px), whatever its depth
  /// source (the name is kept from when only dense pixels were checked).
  double min_dense_gradient = 3.0;
  double huber_threshold = 9.0;         ///< Huber kernel width (intensity units)
  double outlier_threshold = 30.0;      ///< |r| above this is an outlier (no gradient, capped energy)
  int max_iterations = 12;              ///< LM iterations per level
  double convergence_eps = 1e-4;        ///< stop when the update norm falls below this
  bool estimate_affine = true;          ///< estimate the brightness transfer (else fixed to the guess)
  /// A result with |log alpha| or |beta| above these (relative to the
  /// reference) is a failure, as in DSO (1.2, 200): the transfer diverged.
  double max_abs_log_alpha = 1.2;
  double max_abs_beta = 200.0;
  double affine_prior_weight = 0.0;     ///< pulls (log alpha, beta) to the initial guess; 0 = free
  /// Hypothesis retrial: a hypothesis whose residual exceeds this factor
  /// times the best so far (at any level) is abandoned; tracking stops at
  /// the first hypothesis with rmse below factor * the previous frame's.
  double retrack_factor = 1.5;

  Status Validate() const;
};

/// A keyframe prepared for tracking: reference pixels with inverse depth and
/// intensity per pyramid level.
class TrackingReference {
 public:
  struct Point {
    float x, y;    ///< pixel at this level
    float rx, ry;  ///< normalised ray (z = 1)
    float idepth;  ///< inverse z-depth
    float intensity;
  };
  TrackingReference() = default;
  static TrackingReference Build(const FramePyramid& keyframe, const DepthBuffer& depth, const TrackerOptions& options);

  int levels() const { return int(points_.size()); }
  const std::vector<Point>& points(int level) const { return points_[level]; }
  const PinholeCamera& camera(int level) const { return cameras_[level]; }
  /// Level-0 pixels whose depth came from sparse VO points (or their
  /// dilation) and from the dense map.
  size_t num_sparse_level0() const { return num_sparse_level0_; }
  size_t num_dense_level0() const { return num_dense_level0_; }

 private:
  std::vector<std::vector<Point>> points_;
  std::vector<PinholeCamera> cameras_;
  size_t num_sparse_level0_ = 0, num_dense_level0_ = 0;
};

struct TrackResult {
  bool ok = false;                ///< finished with enough valid residuals
  SE3 T_frame_ref;                ///< maps reference-keyframe coordinates to the frame's
  AffineTransfer transfer;        ///< I_frame ~= alpha * I_ref + beta
  double rmse = 0.0;              ///< level-0 residual RMS (outliers count as the threshold)
  std::vector<double> level_rmse; ///< per level, level 0 first
  double inlier_ratio = 0.0;      ///< level 0
  /// RMS optical flow at level 0 (px) of the full motion and of the
  /// translation alone (DSO's keyframe criteria).
  double flow_px = 0.0;
  double flow_translation_px = 0.0;
  int hypothesis = -1;  ///< which initial guess won (TrackWithHypotheses)
};

class CoarseTracker {
 public:
  explicit CoarseTracker(const TrackerOptions& options) : options_(options) {}
  const TrackerOptions& options() const { return options_; }

  /// Aligns `frame` to `ref` from one initial guess. `abort_rmse` (per
  /// level, may be empty) stops early when a level ends above it.
  TrackResult Track(const TrackingReference& ref, const FramePyramid& frame, const SE3& T_frame_ref_init,
                    const AffineTransfer& transfer_init, const std::vector<double>& abort_rmse = {}) const;

  /// Tries initial poses in order (constant velocity first, then others),
  /// as DSO does, and returns the best; `previous_rmse` (level 0 of the
  /// previous frame; <= 0 if none) lets it stop at the first good one.
  TrackResult TrackWithHypotheses(const TrackingReference& ref, const FramePyramid& frame,
                                  const std::vector<SE3>& T_frame_ref_hypotheses, const AffineTransfer& transfer_init,
                                  double previous_rmse) const;

 private:
  TrackerOptions options_;
};

/// DSO-style initial guesses for a new frame, given the last frame's pose
/// relative to the reference (T_last_ref) and the last inter-frame motion
/// (T_last_prev): constant velocity, twice and half that motion, no motion,
/// then small rotations (about 1.5 degrees) about each axis around the
/// constant-velocity guess.
std::vector<SE3> MotionHypotheses(const SE3& T_last_ref, const SE3& T_last_prev);

}  // namespace tandem::vo
