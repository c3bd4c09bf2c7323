// In-memory PLY / OBJ serialisation of a mesh for DownloadMesh (the common
// library's writers take paths).
#pragma once

#include <string>

#include "tandem/common/mesh.h"

namespace tandem::service {

/// Binary little-endian PLY: vertex x y z (float) [red green blue (uchar)], face list.
std::string PlyBytes(const TriangleMesh& mesh);
/// OBJ with the "v x y z r g b" colour extension (colours in [0, 1]).
std::string ObjBytes(const TriangleMesh& mesh);

}  // namespace tandem::service
