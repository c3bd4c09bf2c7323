// Dense depth from outside the VO (the server's TSDF ray-cast) re-expressed
// in another keyframe's camera.
//
// Conventions: a DepthMap here is z-depth along the optical axis (0 or
// non-finite = none) of the VO's own pinhole camera (same intrinsics and
// size as the frames the VO tracks), in VO scale: the server fuses and
// renders in the VO's world frame, so no Sim(3) is involved. A rendered map
// carries the pose it was rendered at, T_world_render (maps render-camera
// coordinates to VO world); that pose, not the keyframe's later refined
// estimate, is what the depth is consistent with.
#pragma once

#include "tandem/common/camera.h"
#include "tandem/common/geometry.h"
#include "tandem/common/image.h"

namespace tandem::vo {

/// Forward-warps `depth` (seen from the source camera) into the target
/// camera: every valid source pixel is unprojected, moved by
/// T_target_source and splatted to its nearest target pixel, the nearest
/// surface winning (z-buffer). Holes stay invalid (0), except single-pixel
/// cracks of magnification between two agreeing neighbours (filled with
/// their mean) and single background pixels seen through such a crack
/// (replaced likewise). Both maps use `camera` and its size.
DepthMap WarpDepth(const DepthMap& depth, const PinholeCamera& camera, const SE3& T_target_source);

}  // namespace tandem::vo
