// Internal interface between the CUDA map's host logic (tsdf_map_cuda.cpp,
// compiled by the host compiler with Eigen) and its kernels (*.cu, compiled
// by nvcc without Eigen). Only plain types cross this boundary; every launch
// takes an explicit stream and returns the launch error (kernels run
// asynchronously, so execution errors surface at the next synchronisation).
#pragma once

#include <cuda_runtime_api.h>

#include <cstddef>
#include <cstdint>

namespace tandem::tsdf::cuda_internal {

constexpr int kBlockSide = 8;  // == kBlockSize; checked in tsdf_map_cuda.cpp
constexpr int kBlockVoxels = kBlockSide * kBlockSide * kBlockSide;

/// Layout twin of tsdf::Voxel (types.h pulls Eigen, which nvcc should not
/// see); static_asserts in tsdf_map_cuda.cpp keep the two identical.
struct GpuVoxel {
  float sdf;
  float weight;
  uint8_t r, g, b, pad;
};

/// Hash keys: block coordinates packed 21 bits per axis (the CPU map's
/// PackBlock), so every valid key is below 2^63 and the two sentinels
/// cannot collide with one.
constexpr uint64_t kEmptyKey = ~uint64_t(0);
constexpr uint64_t kTombstoneKey = ~uint64_t(0) - 1;
constexpr int64_t kPackOffset = int64_t(1) << 20;

/// Open addressing with linear probing; capacity = mask + 1, a power of two.
struct HashTableView {
  uint64_t* keys = nullptr;
  int32_t* values = nullptr;  // block slot in the pool; unused for key sets
  uint32_t mask = 0;
};

/// T_a_b as a row-major rotation and a translation (float, converted on the
/// host exactly like the CPU map does).
struct RigidF {
  float R[9];
  float t[3];
};

struct PinholeF {
  float fx, fy, cx, cy;
  int width, height;
};

// ---- hash tables (block_hash.cu) ----

/// Sets every key to kEmptyKey.
cudaError_t ClearHashKeys(uint64_t* keys, size_t capacity, cudaStream_t stream);
/// Inserts n (key, value) pairs whose keys are distinct and absent from the
/// table. Pairs that find no free entry bump *failures (device int).
cudaError_t HashInsert(HashTableView table, const uint64_t* keys, const int32_t* values, int n, int* failures,
                       cudaStream_t stream);
/// Replaces the given keys (when present) by tombstones.
cudaError_t HashErase(HashTableView table, const uint64_t* keys, int n, cudaStream_t stream);
/// values_out[i] = slot of keys[i], or -1 (test and debugging helper).
cudaError_t HashFind(HashTableView table, const uint64_t* keys, int n, int32_t* values_out, cudaStream_t stream);

// ---- integration (integrate.cu) ----

struct CollectParams {
  const float* depth = nullptr;  // width * height, row-major
  PinholeF camera{};
  RigidF T_world_cam{};
  float min_depth = 0, max_depth = 0, truncation = 0, block_size = 0;
  int samples = 0;       // ray samples across [d - trunc, d + trunc]
  HashTableView set{};   // the frame's touched-block set (keys only)
  uint64_t* list = nullptr;  // unique touched keys, in insertion order
  int list_capacity = 0;     // also the capacity of work (items) and fresh
  HashTableView table{};     // the map's block table (read only)
  int32_t* work = nullptr;   // touched blocks already in the table: slot, block x, y, z
  uint64_t* fresh = nullptr; // touched keys not in the table
  /// [0] = keys inserted, [1] = overflow flag, [5] = work items, [6] = fresh keys
  /// (the host zeroes 0, 1, 5 and 6).
  int* counters = nullptr;
};
/// One thread per pixel: every block its truncation band passes through.
/// Each distinct block goes once into list and once into work or fresh.
cudaError_t CollectBlocks(const CollectParams& p, cudaStream_t stream);

/// Zeroes the voxels and the mesh-dirty flag of freshly allocated slots.
cudaError_t ResetBlocks(GpuVoxel* pool, uint8_t* slot_dirty, const int32_t* slots, int n, cudaStream_t stream);

struct IntegrateParams {
  GpuVoxel* pool = nullptr;
  /// Per pool slot: set to 1 for the block b - d (d in {0, 1}^3, when
  /// allocated) of every block b in which a voxel changed: the blocks whose
  /// meshes read b's voxels (TsdfMap::MarkMeshDirty).
  uint8_t* slot_dirty = nullptr;
  HashTableView table{};
  const int32_t* work = nullptr;     // per work item: slot, block x, y, z
  int num_work = 0;
  const float* depth = nullptr;
  const uint8_t* color = nullptr;    // RGB, 3 bytes per pixel, or null
  PinholeF camera{};
  RigidF T_cam_world{};
  float voxel_size = 0, block_size = 0, truncation = 0, min_depth = 0, max_depth = 0, max_weight = 0;
};
/// One CUDA block per voxel block, one thread per voxel.
cudaError_t IntegrateBlocks(const IntegrateParams& p, cudaStream_t stream);

// ---- ray-casting (raycast.cu) ----

/// Ray start depths per kTileSide x kTileSide tile of pixels, as TsdfMap::Raycast
/// finds them: for every allocated block, the nearest camera z of its
/// corners goes (atomically, as float bits clamped at 0) into every tile its
/// projection may cover. The host clears tiles to kNoTile bytes first.
constexpr int kTileSide = 4;
constexpr int kNoTileByte = 0x7f;  // memset byte: 0x7f7f7f7f = 3.4e38f, "no block"
struct TileStartParams {
  const uint64_t* keys = nullptr;  // per pool slot: packed block key, or kEmptyKey for a free slot
  int num_keys = 0;
  PinholeF camera{};
  RigidF T_cam_world{};  // rotation R_cw and the camera centre in world coordinates as t (not t_cw)
  float block_size = 0, min_depth = 0, max_depth = 0;
  int* tiles = nullptr;  // tiles_x * tiles_y float bits
  int tiles_x = 0, tiles_y = 0;
};
cudaError_t TileStarts(const TileStartParams& p, cudaStream_t stream);

struct RaycastParams {
  const int* tiles = nullptr;  // from TileStarts (tiles_x = ceil(width / kTileSide))
  HashTableView table{};
  const GpuVoxel* pool = nullptr;
  PinholeF camera{};
  RigidF T_world_cam{};
  float voxel_size = 0, inv_voxel_size = 0, block_size = 0, truncation = 0;
  float min_depth = 0, max_depth = 0;
  float* depth = nullptr;     // width * height, always written (0 = no hit)
  uint8_t* color = nullptr;   // 3 bytes per pixel, or null
  float* normals = nullptr;   // 3 floats per pixel (world frame), or null
};
cudaError_t Raycast(const RaycastParams& p, cudaStream_t stream);

// ---- marching cubes (mesh.cu) ----

/// Copies the case table to this device's constant memory (once per device;
/// thread-safe). num_triangles[256], edges[256][12][3], edge_corners[12][2].
cudaError_t UploadCubeCases(const uint8_t* num_triangles, const uint8_t* edges, const int* edge_corners,
                            cudaStream_t stream);

/// The blocks to mesh, listed on the device: every pool slot below
/// num_slots whose key is live and whose device flag (set by the integrate
/// kernel) or host flag (evictions, FromCpu; may be null) is set. Clears
/// every device flag it reads. Listed in no fixed order (a warp-aggregated
/// atomic append); each listed block gets `item_stride` ints in items, the
/// first its slot, and x, y, z in blocks.
struct DirtyListParams {
  const uint64_t* slot_keys = nullptr;  // per slot: packed key, or kEmptyKey
  int num_slots = 0;
  uint8_t* device_dirty = nullptr;
  const uint8_t* host_dirty = nullptr;
  int* count = nullptr;  // device int, zeroed by the host
  int32_t* items = nullptr;
  int item_stride = 0;
  int32_t* blocks = nullptr;
};
cudaError_t ListDirtyBlocks(const DirtyListParams& p, cudaStream_t stream);

struct MeshParams {
  HashTableView table{};
  const GpuVoxel* pool = nullptr;
  const int32_t* blocks = nullptr;  // x, y, z per block to mesh
  int num_blocks = 0;               // blocks launched (an upper bound when num_blocks_device is set)
  /// When set, only the first *num_blocks_device blocks are meshed (the
  /// count ListDirtyBlocks made; the host does not know it at launch).
  const int* num_blocks_device = nullptr;
  float voxel_size = 0;
  float* vertices = nullptr;      // 3 floats per vertex
  uint8_t* colors = nullptr;      // 3 bytes per vertex
  int32_t* triangles = nullptr;   // 3 block-local vertex indices per triangle
  int vertex_capacity = 0, triangle_capacity = 0;
  int* counters = nullptr;        // [0] vertices, [1] triangles (totals, even past capacity)
  /// Per block, at records[record_stride * block]: vertex base, count,
  /// triangle base, count.
  int* records = nullptr;
  int record_stride = 4;
};
/// One CUDA block per voxel block, one thread per cube. Output is written
/// only when the totals fit the capacities; otherwise the caller grows the
/// buffers to counters[] and runs it again.
cudaError_t MeshBlocks(const MeshParams& p, cudaStream_t stream);

/// True when this binary holds kernels the current device can run.
bool KernelsRunnable();

}  // namespace tandem::tsdf::cuda_internal
