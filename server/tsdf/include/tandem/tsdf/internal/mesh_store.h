// The per-block mesh store shared by the CPU and CUDA maps: block meshes
// with versions, and removed blocks (version UINT64_MAX until the next
// UpdateMesh gives them one). Both maps answer MeshChangesSince and
// ExtractMesh from it alike.
//
// A stored block mesh is either owned (`mesh`, what the CPU map makes) or a
// view into a shared, reference-counted chunk (`chunk` + offsets/counts:
// one UpdateMesh of the CUDA map copies all its block meshes into one
// chunk). A view is copied out only when MeshChangesSince / ExtractMesh
// asks, so answers are the same either way.
#pragma once

#include <cstdint>
#include <memory>
#include <unordered_map>

#include "tandem/common/mesh.h"
#include "tandem/tsdf/types.h"

namespace tandem::tsdf {
struct MeshDelta;
}

namespace tandem::tsdf::internal {

/// Host arrays holding many block meshes; the owner frees them when the
/// last view goes (the derived type decides how).
struct MeshChunk {
  virtual ~MeshChunk() = default;
  const float* vertices = nullptr;    // 3 per vertex
  const uint8_t* colors = nullptr;    // 3 per vertex
  const int32_t* triangles = nullptr; // 3 per triangle, indices local to the block
};

struct StoredMesh {
  uint64_t version = 0;
  TriangleMesh mesh;                         // owned (when chunk is null)
  std::shared_ptr<const MeshChunk> chunk;    // or a view into a chunk
  uint32_t first_vertex = 0, num_vertices = 0, first_triangle = 0, num_triangles = 0;

  bool empty() const { return chunk ? num_triangles == 0 : mesh.empty(); }
  /// The mesh as a TriangleMesh (a copy out of the chunk for a view).
  TriangleMesh Materialize() const;
  /// Makes it an owned empty mesh (drops any view).
  void Clear() {
    mesh = TriangleMesh();
    chunk.reset();
    first_vertex = num_vertices = first_triangle = num_triangles = 0;
  }
};

using MeshStore = std::unordered_map<BlockIndex, StoredMesh, BlockIndexHash>;

/// Block meshes newer than `since` (since = 0: the whole current mesh,
/// without empty blocks), sorted by block index.
MeshDelta MeshStoreChangesSince(const MeshStore& store, uint64_t generation, uint64_t since);
/// All non-empty block meshes joined, in block-index order.
TriangleMesh MeshStoreExtract(const MeshStore& store);

}  // namespace tandem::tsdf::internal
