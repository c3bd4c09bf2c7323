// The CUDA voxel-hashed TSDF map: the behaviour of TsdfMap (tsdf_map.h) on a
// GPU. Same blocks, same voxel values, same ray-cast depths and the same
// block meshes (vertex order included) for the same inputs, up to float
// rounding; the CUDA tests check this against the CPU map.
//
// Memory lives on one device: a pool of 8^3-voxel blocks and an open-
// addressing hash table from block index to pool slot. The host keeps a
// mirror of the block list (index -> slot), which is where the memory
// budget, slot free list and mesh versions are handled, exactly as in
// TsdfMap. See server/tsdf/src/cuda/README.md for the kernels.
//
// Streams: all work of a map goes to one CUDA stream (the config's, or one
// the map owns), never the default stream, so maps of different sessions on
// different streams run concurrently. Calls that return host data
// synchronise only that stream. A map is not thread-safe: one caller at a
// time (like TsdfMap). Device-pointer inputs and outputs are ordered on
// stream(): produce inputs on it (or make it wait on an event) and read
// outputs after synchronising it.
//
// This header needs only the CUDA runtime API headers, not nvcc.
#pragma once

#include <cuda_runtime_api.h>

#include <cstdint>
#include <memory>
#include <unordered_map>
#include <vector>

#include "tandem/common/camera.h"
#include "tandem/common/geometry.h"
#include "tandem/common/image.h"
#include "tandem/common/mesh.h"
#include "tandem/common/status.h"
#include "tandem/cuda/cuda_utils.h"
#include "tandem/tsdf/tsdf_map.h"
#include "tandem/tsdf/types.h"

namespace tandem::tsdf {

struct CudaTsdfConfig {
  static constexpr int kDefaultInitialBlockCapacity = 4096;  // 24 MiB of voxels
  static constexpr int kDefaultHashCapacity = 1 << 16;
  static constexpr int kDefaultMaxHashCapacity = 1 << 26;
  static constexpr int kDefaultTouchedCapacity = 1 << 16;

  /// CUDA device index.
  int device = 0;
  /// Stream for all of the map's work; nullptr: the map creates and owns one.
  /// An external stream must outlive the map and must not be the legacy
  /// default stream (pass a real stream).
  cudaStream_t stream = nullptr;
  /// Pool blocks allocated up front; the pool doubles when it runs out.
  int initial_block_capacity = kDefaultInitialBlockCapacity;
  /// Hard limit on pool blocks (0 = GPU memory is the limit). Going past it
  /// fails Integrate with ResourceExhausted; TsdfOptions::max_blocks is the
  /// soft budget with a policy, and must not exceed this.
  int max_block_capacity = 0;
  /// Hash table entries (a power of two). The table is rebuilt twice as
  /// large when live and deleted entries pass half of it.
  int hash_capacity = kDefaultHashCapacity;
  /// Largest table the map grows to (a power of two, >= hash_capacity).
  /// When the blocks would fill it, Integrate fails with ResourceExhausted.
  int max_hash_capacity = kDefaultMaxHashCapacity;
  /// Initial size of the per-frame set of touched blocks (a power of two);
  /// it grows on its own (a frame that overflows it is collected again).
  int touched_capacity = kDefaultTouchedCapacity;

  /// Names the first bad field.
  Status Validate() const;
};

/// Where Raycast writes on the device (row-major, width * height pixels,
/// valid for the whole call's stream order). depth is required; color (RGB
/// bytes) and normals (3 floats, world frame) are filled when non-null and
/// asked for in the options.
struct RaycastDeviceOutput {
  float* depth = nullptr;
  Rgb8* color = nullptr;
  float* normals_world = nullptr;
};

/// Device time (ms) of the kernels alone of the last call of each stage:
/// CUDA events on the map's stream around its kernel launches, so host
/// work, waits and host<->device copies are left out (what a stage costs
/// the GPU, against the wall-clock time it costs its caller). -1: the stage
/// has not run since timing was switched on.
struct CudaKernelTimes {
  double integrate_ms = -1;  ///< Integrate: touched-block collection, slot set-up, voxel update
  double raycast_ms = -1;    ///< Raycast: tile pass and ray march
  double mesh_ms = -1;       ///< UpdateMesh: dirty-block list and marching cubes
};

/// True when a CUDA device is present and this build's kernels run on it.
bool CudaTsdfAvailable();

class CudaTsdfMap {
 public:
  /// Fails when the options or config are invalid (the message names the
  /// field), or the device cannot be used or allocated on.
  static StatusOr<std::unique_ptr<CudaTsdfMap>> Create(const TsdfOptions& options, const CudaTsdfConfig& config);
  /// Uploads a CPU map (its options, blocks and voxels); every block is
  /// meshed at the next UpdateMesh, as after TsdfMap::Load.
  static StatusOr<std::unique_ptr<CudaTsdfMap>> FromCpu(const TsdfMap& map, const CudaTsdfConfig& config);
  ~CudaTsdfMap();
  CudaTsdfMap(const CudaTsdfMap&) = delete;
  CudaTsdfMap& operator=(const CudaTsdfMap&) = delete;

  const TsdfOptions& options() const { return options_; }
  const CudaTsdfConfig& config() const { return config_; }
  cudaStream_t stream() const { return stream_; }
  size_t num_blocks() const { return blocks_.size(); }
  /// Voxel memory in use, counted like TsdfMap::voxel_bytes (slots ever
  /// used; freed slots are reused first).
  size_t voxel_bytes() const { return size_t(slots_used_) * kVoxelsPerBlock * sizeof(Voxel); }
  /// All device memory the map holds (pool capacity, tables, scratch).
  size_t device_bytes() const;
  /// Allocated blocks, sorted.
  std::vector<BlockIndex> BlockIndices() const;

  /// Fuses a host depth map (and optional colour image of the same size).
  /// Synchronises stream() once (twice when over 4096 blocks and twice the
  /// last frame's are new), to read back the frame's new blocks;
  /// returns with the voxel update queued on stream() (the inputs are
  /// copied, the block list and stats are final; everything that reads the
  /// map runs after it in stream order, and its errors surface there).
  StatusOr<IntegrateStats> Integrate(const DepthMap& depth, const ImageRgb* color, const PinholeCamera& camera,
                                     const SE3& T_world_cam);
  /// The same from device memory: depth_device holds camera.width *
  /// camera.height floats (row-major), color_device as many Rgb8 or null.
  /// Returns when the update is done, so the inputs may then be reused.
  StatusOr<IntegrateStats> Integrate(const float* depth_device, const Rgb8* color_device,
                                     const PinholeCamera& camera, const SE3& T_world_cam);

  /// Renders depth (and colour, normals) as TsdfMap::Raycast does.
  StatusOr<RaycastResult> Raycast(const PinholeCamera& camera, const SE3& T_world_cam,
                                  const RaycastOptions& options = {});
  /// Renders into device memory on stream() without synchronising.
  Status Raycast(const PinholeCamera& camera, const SE3& T_world_cam, const RaycastOptions& options,
                 const RaycastDeviceOutput& out);

  /// Re-meshes the blocks changed since the last call; returns how many
  /// (like TsdfMap::UpdateMesh). Fails only on CUDA errors, leaving the
  /// meshes as they were.
  StatusOr<size_t> TryUpdateMesh();
  /// TsdfMap's signature (generic code drives both maps): 0 on a CUDA error,
  /// which last_error() then holds.
  size_t UpdateMesh();
  /// The error of the last UpdateMesh that failed (Ok when none did).
  const Status& last_error() const { return last_error_; }
  uint64_t generation() const { return generation_; }
  /// As TsdfMap::MeshChangesSince (call UpdateMesh first).
  MeshDelta MeshChangesSince(uint64_t since) const;
  /// All block meshes joined, in block order (call UpdateMesh first).
  TriangleMesh ExtractMesh() const;

  /// Downloads the map into a CPU map (which can Save it); its blocks are
  /// meshed at its next UpdateMesh.
  StatusOr<std::unique_ptr<TsdfMap>> ToCpu() const;

  /// Records CUDA events around the kernels of every Integrate, Raycast and
  /// UpdateMesh (off by default; a few event records per call when on).
  /// For benchmarks.
  void set_kernel_timing(bool on) { kernel_timing_ = on; }
  /// The kernel times of the last timed calls; waits for those events only.
  StatusOr<CudaKernelTimes> kernel_times() const;

 private:
  struct BlockInfo {
    int slot = 0;
  };
  struct Buffers;  // device memory and pinned staging (tsdf_map_cuda.cpp)

  CudaTsdfMap(const TsdfOptions& options, const CudaTsdfConfig& config);
  Status Init();
  StatusOr<IntegrateStats> IntegrateOnDevice(const float* depth, const uint8_t* color, const PinholeCamera& camera,
                                             const SE3& T_world_cam);
  /// The frame's touched blocks: those already in the map are work items
  /// on the device (set_work), the new keys come back.
  struct TouchedBlocks {
    size_t num_touched = 0, num_existing = 0;
    std::vector<uint64_t> fresh;  // in no fixed order
  };
  Status CollectTouched(const float* depth, const PinholeCamera& camera, const SE3& T_world_cam,
                        TouchedBlocks* touched);
  Status GrowTouchedSet(int capacity);
  Status EnsurePoolCapacity(int slots);
  Status RebuildHashTable(int capacity);
  /// Lists the live dirty blocks on the device, meshes them there and
  /// queues the copy of all their meshes into one page-locked chunk. Returns
  /// when the items (5 ints per block: slot, first vertex, vertices, first
  /// triangle, triangles; pointing into the chunk) are on the host; the
  /// chunk may still be copying (synchronise the stream before reading it).
  /// On failure after the list came back, its blocks are flagged dirty on
  /// the host.
  Status MeshDirtyBlocks(size_t* num_dirty, const int32_t** items, std::shared_ptr<const internal::MeshChunk>* chunk);
  /// Frees mostly-unused mesh chunks (their last views become owned meshes).
  void CompactMeshChunks();
  int AllocateSlot(uint64_t key);
  /// Uploads the changed range of slot_keys_ (the ray-cast's tile pass and
  /// the dirty-block list read it) through pinned memory, asynchronously.
  Status UploadSlotKeys();
  void SlotKeyChanged(size_t slot);
  enum class Stage { kIntegrate = 0, kRaycast = 1, kMesh = 2 };
  /// Kernel timing (when on): a stage call starts afresh, then brackets
  /// each run of kernels with Begin / End.
  void TimerStart(Stage stage);
  Status TimerBegin(Stage stage);
  Status TimerEnd(Stage stage);
  void RemoveBlock(uint64_t key);
  void MarkMeshDirty(const BlockIndex& index);

  TsdfOptions options_;
  CudaTsdfConfig config_;
  cuda::Stream owned_stream_;  // when the config gives none
  cudaStream_t stream_ = nullptr;
  std::unique_ptr<Buffers> buffers_;

  // Host mirror of the device table: packed block key -> slot.
  std::unordered_map<uint64_t, BlockInfo> blocks_;
  std::vector<int> free_slots_;
  std::vector<uint64_t> slot_keys_;  // pool slot -> its key (all ones when free), slots_used_ long
  // Pool slot -> mesh dirty, as marked on the host (evictions, FromCpu); the
  // integrate kernel marks a device copy, merged in at UpdateMesh.
  std::vector<uint8_t> slot_mesh_dirty_;
  // Slots whose keys the device copy lacks: [lo, hi) (empty when lo >= hi).
  size_t slot_keys_stale_lo_ = 0, slot_keys_stale_hi_ = 0;
  bool host_dirty_pending_ = false;  // slot_mesh_dirty_ has a flag set (upload it at UpdateMesh)
  // Pool slot -> its block's entry in meshes_ (entries are never erased, and
  // unordered_map keeps references stable), nullptr while not looked up, or
  // a sentinel (NoStoredMesh() in the .cpp) while the block has no entry;
  // reset when the slot changes hands.
  std::vector<internal::StoredMesh*> slot_meshes_;
  size_t last_mesh_vertices_ = 0, last_mesh_triangles_ = 0, last_dirty_ = 0;  // size the next UpdateMesh's guesses
  bool kernel_timing_ = false;
  int slots_used_ = 0;        // high-water mark of slots
  int hash_tombstones_ = 0;   // erased entries still occupying the device table
  size_t fresh_hint_ = 0;     // new blocks of the last frame (sizes the speculative read-back)

  internal::MeshStore meshes_;
  std::vector<BlockIndex> removed_pending_;  // store entries RemoveBlock marked "removed, pending"
  uint64_t generation_ = 0;
  Status last_error_;
};

}  // namespace tandem::tsdf
