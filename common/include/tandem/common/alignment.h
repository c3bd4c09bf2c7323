// Least-squares alignment of corresponding point sets (Umeyama, PAMI 1991).
#pragma once

#include <vector>

#include "tandem/common/geometry.h"
#include "tandem/common/status.h"

namespace tandem {

/// Finds the transform T minimising sum |dst_i - T src_i|^2: a similarity
/// (with_scale) or a rigid transform (scale fixed to 1). Needs at least 3
/// non-collinear correspondences; fails otherwise.
StatusOr<Sim3> UmeyamaAlignment(const std::vector<Vec3>& src, const std::vector<Vec3>& dst, bool with_scale);

}  // namespace tandem
