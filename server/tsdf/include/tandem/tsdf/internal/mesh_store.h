// The per-block mesh store shared by the CPU and CUDA maps: block meshes
// with versions, and removed blocks (version UINT64_MAX until the next
// UpdateMesh gives them one). Both maps answer MeshChangesSince and
// ExtractMesh from it alike.
#pragma once

#include <cstdint>
#include <unordered_map>

#include "tandem/tsdf/tsdf_map.h"

namespace tandem::tsdf::internal {

using MeshStore = std::unordered_map<BlockIndex, BlockMesh, BlockIndexHash>;

/// Block meshes newer than `since` (since = 0: the whole current mesh,
/// without empty blocks), sorted by block index.
MeshDelta MeshStoreChangesSince(const MeshStore& store, uint64_t generation, uint64_t since);
/// All non-empty block meshes joined, in block-index order.
TriangleMesh MeshStoreExtract(const MeshStore& store);

}  // namespace tandem::tsdf::internal
