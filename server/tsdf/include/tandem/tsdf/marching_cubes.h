// Marching cubes, with the case table derived at start-up from a face rule
// instead of a hand-typed table: on every cube face, each run of "inside"
// (negative) corners is cut off by one segment; segments chain into loops
// around the cube and loops are fanned into triangles. The rule depends only
// on a face's four corners, so the two cubes sharing a face always cut it
// alike and the surface has no cracks, across blocks too.
#pragma once

#include <array>
#include <cstdint>

#include "tandem/tsdf/types.h"

namespace tandem::tsdf {

/// Cube corner k sits at offset (k & 1, (k >> 1) & 1, (k >> 2) & 1).
/// Edge e joins corners kEdgeCorners[e][0] and kEdgeCorners[e][1].
extern const int kEdgeCorners[12][2];

/// Triangles of one case: up to 5 (there are at most 12 crossing edges and
/// each loop of n edges gives n - 2 triangles), as edge indices, wound so
/// that normals point towards positive distance (free space).
struct CubeCase {
  uint8_t num_triangles = 0;
  uint8_t edges[12][3];  // generous: the face rule never exceeds 12 triangles
};

/// The 256 cases, indexed by the bit mask of corners with sdf < 0.
const std::array<CubeCase, 256>& CubeCases();

}  // namespace tandem::tsdf
