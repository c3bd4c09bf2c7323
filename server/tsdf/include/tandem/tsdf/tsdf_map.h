// The CPU voxel-hashed TSDF map: the reference implementation of
// integration, ray-casting, incremental meshing, the memory budget and map
// files. The CUDA map (tsdf_map_cuda.h) follows the same behaviour.
//
// Frames: poses are T_world_cam (camera -> world); depth maps hold z-depth
// along the optical axis (0 = none) for the given pinhole intrinsics.
#pragma once

#include <cstdint>
#include <atomic>
#include <memory>
#include <mutex>
#include <string>
#include <unordered_map>
#include <vector>

#include "tandem/common/camera.h"
#include "tandem/common/geometry.h"
#include "tandem/common/image.h"
#include "tandem/common/mesh.h"
#include "tandem/common/status.h"
#include "tandem/tsdf/internal/block_hash.h"
#include "tandem/tsdf/internal/mesh_store.h"
#include "tandem/tsdf/types.h"

namespace tandem::tsdf {

struct IntegrateStats {
  size_t blocks_touched = 0;    // blocks in the frame's truncation band
  size_t blocks_allocated = 0;  // of those, new
  size_t blocks_refused = 0;    // not allocated: budget reached (kRefuse, or nothing left to evict)
  size_t blocks_evicted = 0;    // removed to make room (kEvictFarthest)
};

struct RaycastOptions {
  float min_depth_m = 0.05f;
  float max_depth_m = 10.0f;
  bool compute_color = true;
  bool compute_normals = false;
  /// Every ray marched from min_depth_m rather than from the start its
  /// pixel tile's blocks allow (a check: the same result, slower; the CUDA
  /// map always starts from its own, looser bound).
  bool start_at_min_depth = false;
};

/// A ray-cast view. Depth is z-depth, 0 where no surface was hit.
struct RaycastResult {
  DepthMap depth;
  ImageRgb color;                        // when asked for
  Image<Eigen::Vector3f> normals_world;  // unit normals (world frame), when asked for; zero where no hit
};

/// The mesh of one block. Its cubes are those whose lowest corner lies in the
/// block, so neighbouring blocks' meshes share border vertices exactly.
struct BlockMesh {
  BlockIndex index;
  uint64_t version = 0;  // the map generation at which this mesh was made
  TriangleMesh mesh;     // empty: the block has no surface or was removed
};

/// Blocks whose mesh changed after a given generation.
struct MeshDelta {
  uint64_t generation = 0;  // the map's generation now: ask for changes since it next time
  std::vector<BlockMesh> blocks;
};

class CudaTsdfMap;

/// What a map file's header says (TsdfMap::ReadFileInfo).
struct MapFileInfo {
  TsdfOptions options;      ///< as saved (num_threads is not saved: its default)
  uint64_t num_blocks = 0;  ///< blocks the file holds
};

class TsdfMap {
 public:
  /// Fails when the options are invalid (the message names the field).
  static StatusOr<std::unique_ptr<TsdfMap>> Create(const TsdfOptions& options);

  const TsdfOptions& options() const { return options_; }
  size_t num_blocks() const { return blocks_.size(); }
  /// Voxel memory in use (the pool), in bytes (as CudaTsdfMap counts it).
  size_t voxel_bytes() const { return pool_.size() * sizeof(Voxel); }
  /// All block memory in use: the pool and the ray-cast's copy of its
  /// distances (4 bytes per voxel, 9^3 per block with the halos), in bytes.
  size_t block_bytes() const { return voxel_bytes() + march_sdf_.size() * sizeof(float); }

  /// Fuses a depth map (and optionally a colour image of the same size).
  StatusOr<IntegrateStats> Integrate(const DepthMap& depth, const ImageRgb* color, const PinholeCamera& camera,
                                     const SE3& T_world_cam);

  /// Renders depth (and colour, normals) by marching each pixel's ray with
  /// trilinear interpolation and refining the zero crossing linearly.
  StatusOr<RaycastResult> Raycast(const PinholeCamera& camera, const SE3& T_world_cam,
                                  const RaycastOptions& options = {}) const;

  /// Re-meshes the blocks changed since the last call; returns how many.
  size_t UpdateMesh();
  /// The current generation (bumped by every UpdateMesh that changed a block).
  uint64_t generation() const { return generation_; }
  /// Block meshes (and removed blocks, as empty meshes) newer than
  /// `since`; since = 0 gives the whole current mesh. Call UpdateMesh first.
  MeshDelta MeshChangesSince(uint64_t since) const;
  /// All block meshes joined (call UpdateMesh first).
  TriangleMesh ExtractMesh() const;

  /// The voxels of a block (kVoxelsPerBlock, VoxelLinearIndex order), or
  /// nullptr when it is not allocated.
  const Voxel* FindBlock(const BlockIndex& index) const;
  std::vector<BlockIndex> BlockIndices() const;
  /// Trilinear SDF at a world point; false where any of the 8 voxels is
  /// unallocated or unobserved.
  bool InterpolateSdf(const Eigen::Vector3f& p_world, float* sdf) const;

  /// Versioned binary file with a checksum; Load verifies both.
  Status Save(const std::string& path) const;
  static StatusOr<std::unique_ptr<TsdfMap>> Load(const std::string& path);
  /// A map file's options and block count from its header alone (neither
  /// the blocks nor the checksum are read): NotFound when it cannot be
  /// opened, DataLoss naming the file when it is not a map file, has a
  /// version this build does not read or is cut short in its header.
  static StatusOr<MapFileInfo> ReadFileInfo(const std::string& path);
  /// Changes the block budget (options().max_blocks; 0: none), e.g. for a
  /// map loaded where a smaller limit applies. FailedPrecondition naming
  /// both numbers when the map already holds more blocks (nothing changes).
  Status SetMaxBlocks(int max_blocks);
  /// Changes the CPU worker threads (options().num_threads; 0: all cores),
  /// which map files do not keep. InvalidArgument when negative.
  Status SetNumThreads(int num_threads);

 private:
  friend class CudaTsdfMap;  // ToCpu fills a map directly (no file round trip)
  explicit TsdfMap(const TsdfOptions& options) : options_(options) {}
  enum SlotState : uint8_t { kSlotFree, kSlotClean, kSlotMeshDirty };

  Voxel* Slot(int slot) { return pool_.data() + size_t(slot) * kVoxelsPerBlock; }
  const Voxel* Slot(int slot) const { return pool_.data() + size_t(slot) * kVoxelsPerBlock; }
  /// Gives a new block a cleared pool slot and registers it; returns the slot.
  int AllocateBlock(const BlockIndex& index);
  /// For filling a map from outside (Load, CudaTsdfMap::ToCpu): adds a block
  /// with cleared voxels, to be meshed at the next UpdateMesh, and returns its
  /// voxels to write; nullptr when the block exists already.
  Voxel* AddBlockForFill(const BlockIndex& index);
  void RemoveBlock(const BlockIndex& index);
  void MarkMeshDirty(const BlockIndex& index);
  TriangleMesh MeshBlock(const BlockIndex& index) const;
  /// Brings march_sdf_ up to date for blocks filled through AddBlockForFill
  /// (their voxels are written after it returns). Safe in const calls.
  void SyncMarchSdf() const;
  float* MarchSlot(int slot) const { return march_sdf_.data() + size_t(slot) * kMarchPerBlock; }
  /// The halo of block b's march array (march) from its allocated +x/+y/+z
  /// neighbours; NaN where one is not allocated.
  void PullMarchHalo(const BlockIndex& b, float* march) const;
  /// Block b's first voxel layers (march; null: b is gone) into the halos of
  /// the blocks before it.
  void PushMarchHalo(const BlockIndex& b, const float* march) const;

  TsdfOptions options_;
  internal::BlockHashMap blocks_;       // block -> pool slot
  internal::BlockHashMap superblocks_;  // superblock (4^3 blocks) -> how many of its blocks are allocated
  std::vector<Voxel> pool_;
  // The ray-cast's copy of the pool's distances, slot by slot, 9^3 per
  // block (its voxels and the first layer of its +x/+y/+z neighbours'):
  // sdf where the voxel is observed, NaN where not (or not allocated).
  // Marching reads 4 bytes per voxel instead of 12, so far more of the map
  // stays in cache, and every trilinear cell lies in one block's array.
  static constexpr int kMarchPerBlock = (kBlockSize + 1) * (kBlockSize + 1) * (kBlockSize + 1);
  mutable std::vector<float> march_sdf_;
  mutable std::vector<int> fill_slots_;  // filled from outside, not yet copied into march_sdf_
  mutable std::atomic<bool> fill_pending_{false};
  mutable std::mutex fill_mutex_;
  std::vector<BlockIndex> slot_block_;  // pool slot -> its block
  std::vector<uint8_t> slot_state_;     // pool slot -> SlotState
  std::vector<int> free_slots_;
  internal::MeshStore meshes_;
  uint64_t generation_ = 0;
};

}  // namespace tandem::tsdf
