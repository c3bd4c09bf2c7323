#include "tandem/tsdf/tsdf_map.h"

#include <algorithm>
#include <atomic>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <cerrno>
#include <cstring>
#include <fstream>
#include <limits>

#include <zlib.h>
#if defined(__x86_64__)
#include <immintrin.h>
#endif

#include "tandem/common/io.h"
#include "tandem/common/parallel.h"
#include "tandem/tsdf/internal/mesh_store.h"
#include "tandem/tsdf/marching_cubes.h"

namespace tandem::tsdf {
namespace {

using Vec3f = Eigen::Vector3f;

// Packs a block index into 64 bits (21 bits per axis, +-2^20 blocks).
inline uint64_t PackBlock(int x, int y, int z) {
  constexpr int64_t kOff = 1 << 20;
  return (uint64_t(x + kOff) << 42) | (uint64_t(y + kOff) << 21) | uint64_t(z + kOff);
}
inline BlockIndex UnpackBlock(uint64_t k) {
  constexpr int64_t kOff = 1 << 20;
  constexpr uint64_t kMask = (1u << 21) - 1;
  return {int32_t(int64_t((k >> 42) & kMask) - kOff), int32_t(int64_t((k >> 21) & kMask) - kOff),
          int32_t(int64_t(k & kMask) - kOff)};
}

// Superblocks group kSuperblockSize^3 blocks; the ray-cast leaves an empty
// superblock in one step instead of crossing its blocks one by one.
constexpr int kSuperblockShift = 2;
constexpr int kSuperblockSize = 1 << kSuperblockShift;
static_assert(kBlockSize == 8, "voxel <-> block shifts below assume 8^3 blocks");

// The ray-cast's copy of a block's distances covers its 8^3 voxels and the
// first voxel layer of its +x, +y, +z neighbours (9^3): a trilinear cell
// whose lowest corner lies in the block reads one array, never a neighbour.
constexpr int kMarchSide = kBlockSize + 1;
constexpr int kMarchPerBlock = kMarchSide * kMarchSide * kMarchSide;
inline int MarchIndex(int x, int y, int z) { return x + kMarchSide * (y + kMarchSide * z); }
constexpr float kUnobserved = std::numeric_limits<float>::quiet_NaN();
inline float MarchValue(const Voxel& v) { return v.weight > 0 ? v.sdf : kUnobserved; }
// The first voxel layer of block b + d (d in {0, 1}^3, not 0: 1 on the axes
// where it lies ahead) into the halo of block b: the entries at 8 on those
// axes; src null: b + d is not allocated (NaN). Both are march arrays.
inline void CopyMarchLayer(const float* src, float* dst, int dx, int dy, int dz) {
  const int nx = dx ? 1 : kBlockSize, ny = dy ? 1 : kBlockSize, nz = dz ? 1 : kBlockSize;
  for (int z = 0; z < nz; ++z) {
    for (int y = 0; y < ny; ++y) {
      for (int x = 0; x < nx; ++x) {
        dst[MarchIndex(dx ? kBlockSize : x, dy ? kBlockSize : y, dz ? kBlockSize : z)] =
            src ? src[MarchIndex(x, y, z)] : kUnobserved;
      }
    }
  }
}

// (Arithmetic right shifts: floor division of negative indices too.)
inline BlockIndex SuperblockOf(const BlockIndex& b) {
  return {b.x >> kSuperblockShift, b.y >> kSuperblockShift, b.z >> kSuperblockShift};
}

// int(std::floor(v)) for |v| < 2^31, without floorf's slow generic path on
// x86-64 baseline (no SSE4.1 round instruction).
inline int FloorToInt(float v) {
  const int i = int(v);  // truncates towards zero
  return i - (float(i) > v);
}

// BlockOf, inlined for the hot loops (the same result).
inline BlockIndex BlockAt(const Vec3f& p, float bs) {
  return {FloorToInt(p.x() / bs), FloorToInt(p.y() / bs), FloorToInt(p.z() / bs)};
}

// std::lround for 0 <= a < 2^23 (halves away from zero), without the libm call.
inline int RoundNonNegative(float a) {
  int i = int(a);
  if (a - float(i) >= 0.5f) ++i;  // exact: a - trunc(a) is representable
  return i;
}

// int(std::lround(a)) when that lies in [0, n), else -1. lround(a) is in
// [0, n) exactly when -0.5 < a < n - 0.5 (and a is not NaN).
inline int PixelIndex(float a, int n) {
  if (!(a > -0.5f && a < float(n) - 0.5f)) return -1;
  return RoundNonNegative(a);  // a in (-0.5, 0) truncates to 0, like lround
}

// Runs fn(worker, begin, end) on chunks of `grain` items of [0, n), handed
// out dynamically so that uneven work (rows, blocks) balances; worker is in
// [0, workers) and each worker runs on one thread. Returns the worker count.
template <typename Fn>
size_t ParallelChunks(size_t n, int num_threads, size_t grain, Fn&& fn) {
  if (n == 0) return 0;
  const size_t workers =
      std::max<size_t>(1, std::min<size_t>(size_t(ResolveThreads(num_threads)), (n + grain - 1) / grain));
  std::atomic<size_t> next{0};
  ParallelFor(workers, int(workers), [&](size_t w0, size_t w1) {
    for (size_t w = w0; w < w1; ++w) {
      for (size_t b = next.fetch_add(grain); b < n; b = next.fetch_add(grain)) fn(w, b, std::min(n, b + grain));
    }
  });
  return workers;
}

// The ray start before a tile's nearest block corner, in blocks.
constexpr float kRayStartMargin = 0.05f;

// Packets of lanes (voxels in integrate, rays in the ray-cast): GCC/Clang
// vector types (SSE on x86-64; plain scalar code where a target has no
// vector unit). Element-wise IEEE arithmetic, the same as scalar code; no
// FMA contraction, as elsewhere. 8-lane packets (F8) are only used in code
// compiled for AVX2 (the second inclusion of lane_ops.h and
// raycast_march.h), so they never cross between ABIs.
constexpr int kLanes = 4;
typedef float F4 __attribute__((vector_size(16)));
typedef int32_t I4 __attribute__((vector_size(16)));  // lane masks: 0 or -1
typedef float F8 __attribute__((vector_size(32)));
typedef int32_t I8 __attribute__((vector_size(32)));
template <typename F>
struct MaskOf;
template <>
struct MaskOf<F4> {
  using type = I4;
};
template <>
struct MaskOf<F8> {
  using type = I8;
};
template <typename F>
using Mask = typename MaskOf<F>::type;
inline F4 Splat(float v) { return F4{} + v; }
#include "lane_ops.h"  // (in the default target; again for AVX2 below)

// What one frame's voxel update needs (integrate, step 3).
struct FrameView {
  Eigen::Matrix3f R_cw;  // world -> camera
  Vec3f t_cw;
  float fx, fy, cx, cy;
  int width, height;
  float voxel_size, block_size, min_depth, max_depth, truncation, max_weight;
  const float* depth;
  const Rgb8* color;  // null: no colour
};

#include "integrate_block.h"  // IntegrateBlock, in the default target

#if defined(__x86_64__)
// The lane code again for AVX2 where the CPU has it (here and for the
// ray-cast below). No FMA (not part of the avx2 target): the results are
// bit-identical.
#pragma GCC push_options
#pragma GCC target("avx2")
namespace avx2 {
#include "lane_ops.h"
#include "integrate_block.h"
}  // namespace avx2
#pragma GCC pop_options
__attribute__((target("avx2"))) bool IntegrateBlockAvx2(const FrameView& f, const BlockIndex& b, Voxel* vox,
                                                        float* march, float* const halo[8]) {
  return avx2::IntegrateBlock(f, b, vox, march, halo);
}
// Whether the CPU runs the AVX2 code.
bool UseAvx2() {
  static const bool avx2 = __builtin_cpu_supports("avx2");
  return avx2;
}
#endif

bool FinitePose(const SE3& T) {
  return T.translation().allFinite() && T.quaternion().coeffs().allFinite();
}

}  // namespace

const char* BudgetPolicyName(BudgetPolicy p) {
  return p == BudgetPolicy::kRefuse ? "refuse" : "evict_farthest";
}

BlockIndex BlockOf(const Eigen::Vector3f& p, float block_size_m) {
  return {int32_t(std::floor(p.x() / block_size_m)), int32_t(std::floor(p.y() / block_size_m)),
          int32_t(std::floor(p.z() / block_size_m))};
}

Status TsdfOptions::Validate() const {
  if (!(voxel_size_m > 0 && std::isfinite(voxel_size_m))) return InvalidArgument("tsdf voxel_size_m must be positive");
  if (!(truncation_m >= voxel_size_m)) {
    return InvalidArgument("tsdf truncation_m must be at least one voxel (voxel_size_m)");
  }
  if (!(max_weight >= 1)) return InvalidArgument("tsdf max_weight must be at least 1");
  if (!(min_depth_m >= 0 && max_depth_m > min_depth_m && std::isfinite(max_depth_m))) {
    return InvalidArgument("tsdf depth range needs 0 <= min_depth_m < max_depth_m (finite)");
  }
  if (max_blocks < 0) return InvalidArgument("tsdf max_blocks must be >= 0 (0 = unlimited)");
  if (num_threads < 0) return InvalidArgument("tsdf num_threads must be >= 0 (0 = all cores)");
  return Status::Ok();
}

StatusOr<std::unique_ptr<TsdfMap>> TsdfMap::Create(const TsdfOptions& options) {
  TANDEM_RETURN_IF_ERROR(options.Validate());
  return std::unique_ptr<TsdfMap>(new TsdfMap(options));
}

const Voxel* TsdfMap::FindBlock(const BlockIndex& index) const {
  const int32_t slot = blocks_.Find(index);
  return slot < 0 ? nullptr : Slot(slot);
}

std::vector<BlockIndex> TsdfMap::BlockIndices() const {
  std::vector<BlockIndex> out;
  out.reserve(blocks_.size());
  for (size_t slot = 0; slot < slot_state_.size(); ++slot) {
    if (slot_state_[slot] != kSlotFree) out.push_back(slot_block_[slot]);
  }
  std::sort(out.begin(), out.end());
  return out;
}

int TsdfMap::AllocateBlock(const BlockIndex& index) {
  int slot;
  if (!free_slots_.empty()) {
    slot = free_slots_.back();
    free_slots_.pop_back();
  } else {
    slot = static_cast<int>(pool_.size() / kVoxelsPerBlock);
    pool_.resize(pool_.size() + kVoxelsPerBlock);
    march_sdf_.resize(march_sdf_.size() + kMarchPerBlock);
    slot_block_.emplace_back();
    slot_state_.push_back(kSlotFree);
  }
  std::fill(Slot(slot), Slot(slot) + kVoxelsPerBlock, Voxel{});
  float* march = MarchSlot(slot);
  std::fill(march, march + kMarchPerBlock, kUnobserved);
  PullMarchHalo(index, march);
  slot_block_[slot] = index;
  slot_state_[slot] = kSlotClean;
  blocks_.Insert(index, slot);
  const BlockIndex super = SuperblockOf(index);
  int32_t* count = superblocks_.FindMutable(super);
  if (count) {
    ++*count;
  } else {
    superblocks_.Insert(super, 1);
  }
  return slot;
}

Voxel* TsdfMap::AddBlockForFill(const BlockIndex& index) {
  if (blocks_.Find(index) >= 0) return nullptr;
  const int slot = AllocateBlock(index);
  slot_state_[slot] = kSlotMeshDirty;
  fill_slots_.push_back(slot);
  fill_pending_.store(true, std::memory_order_release);
  return Slot(slot);
}

void TsdfMap::SyncMarchSdf() const {
  if (!fill_pending_.load(std::memory_order_acquire)) return;
  std::lock_guard<std::mutex> lock(fill_mutex_);
  if (!fill_pending_.load(std::memory_order_relaxed)) return;
  // Own voxels first, then the halos both ways (a filled block's
  // neighbours may be filled blocks too).
  for (const int slot : fill_slots_) {
    if (slot_state_[size_t(slot)] == kSlotFree) continue;  // removed since
    const Voxel* v = Slot(slot);
    float* march = MarchSlot(slot);
    for (int z = 0; z < kBlockSize; ++z) {
      for (int y = 0; y < kBlockSize; ++y) {
        for (int x = 0; x < kBlockSize; ++x) march[MarchIndex(x, y, z)] = MarchValue(v[VoxelLinearIndex(x, y, z)]);
      }
    }
  }
  for (const int slot : fill_slots_) {
    if (slot_state_[size_t(slot)] == kSlotFree) continue;
    PullMarchHalo(slot_block_[size_t(slot)], MarchSlot(slot));
    PushMarchHalo(slot_block_[size_t(slot)], MarchSlot(slot));
  }
  fill_slots_.clear();
  fill_pending_.store(false, std::memory_order_release);
}

void TsdfMap::PullMarchHalo(const BlockIndex& b, float* march) const {
  for (int d = 1; d < 8; ++d) {
    const int dx = d & 1, dy = (d >> 1) & 1, dz = (d >> 2) & 1;
    const int32_t slot = blocks_.Find({b.x + dx, b.y + dy, b.z + dz});
    CopyMarchLayer(slot < 0 ? nullptr : MarchSlot(slot), march, dx, dy, dz);
  }
}

void TsdfMap::PushMarchHalo(const BlockIndex& b, const float* march) const {
  for (int d = 1; d < 8; ++d) {
    const int dx = d & 1, dy = (d >> 1) & 1, dz = (d >> 2) & 1;
    const int32_t slot = blocks_.Find({b.x - dx, b.y - dy, b.z - dz});
    if (slot >= 0) CopyMarchLayer(march, MarchSlot(slot), dx, dy, dz);
  }
}

void TsdfMap::MarkMeshDirty(const BlockIndex& b) {
  // Cubes of block b - d read voxels of b for d in {0, 1}^3.
  for (int dz = 0; dz < 2; ++dz) {
    for (int dy = 0; dy < 2; ++dy) {
      for (int dx = 0; dx < 2; ++dx) {
        const int32_t slot = blocks_.Find({b.x - dx, b.y - dy, b.z - dz});
        if (slot >= 0) slot_state_[slot] = kSlotMeshDirty;
      }
    }
  }
}

void TsdfMap::RemoveBlock(const BlockIndex& index) {
  const int32_t slot = blocks_.Find(index);
  if (slot < 0) return;
  free_slots_.push_back(slot);
  slot_state_[slot] = kSlotFree;
  blocks_.Erase(index);
  PushMarchHalo(index, nullptr);  // the neighbours' halos: unallocated
  const BlockIndex super = SuperblockOf(index);
  int32_t* count = superblocks_.FindMutable(super);
  if (count && --*count == 0) superblocks_.Erase(super);
  // Its mesh is cleared at the next UpdateMesh; neighbours lose border cubes.
  auto m = meshes_.find(index);
  if (m != meshes_.end()) m->second.version = UINT64_MAX;  // marks "removed, pending"
  MarkMeshDirty(index);
}

StatusOr<IntegrateStats> TsdfMap::Integrate(const DepthMap& depth, const ImageRgb* color,
                                            const PinholeCamera& camera, const SE3& T_world_cam) {
  TANDEM_RETURN_IF_ERROR(camera.Validate());
  if (depth.width() != camera.width || depth.height() != camera.height) {
    return InvalidArgument("depth map is " + std::to_string(depth.width()) + "x" + std::to_string(depth.height()) +
                           " but the camera is " + std::to_string(camera.width) + "x" + std::to_string(camera.height));
  }
  if (color && (color->width() != depth.width() || color->height() != depth.height())) {
    return InvalidArgument("colour image size differs from the depth map's");
  }
  if (!FinitePose(T_world_cam)) return InvalidArgument("camera pose is not finite");

  const float trunc = options_.truncation_m;
  const float bs = options_.block_size_m();
  const float vs = options_.voxel_size_m;
  const float dmin = std::max(options_.min_depth_m, 1e-6f);
  const float dmax = options_.max_depth_m;
  const Eigen::Matrix3f R_wc = T_world_cam.rotation().cast<float>();
  const Vec3f t_wc = T_world_cam.translation().cast<float>();
  const float fx = float(camera.fx), fy = float(camera.fy), cx = float(camera.cx), cy = float(camera.cy);
  const int W = camera.width, H = camera.height;
  const int threads = ResolveThreads(options_.num_threads);

  // 1. Blocks in the truncation band of every pixel's surface point, in a
  // hash set per worker (rows handed out dynamically), then merged.
  const int samples = int(std::ceil(2.0f * trunc / (0.5f * bs))) + 1;
  std::vector<internal::KeySet> touched_local(size_t(threads), internal::KeySet(blocks_.size() / 2 + 1024));
  ParallelChunks(size_t(H), threads, 8, [&](size_t worker, size_t y0, size_t y1) {
    internal::KeySet& set = touched_local[worker];
    // The s-th sample of neighbouring pixels usually falls in the same block
    // as this pixel's: remember the last key per sample index and skip the
    // set probe for repeats (the set is the same either way).
    std::vector<uint64_t> last(size_t(samples), UINT64_MAX);
    for (size_t y = y0; y < y1; ++y) {
      const float* drow = depth.row(int(y));
      for (int x = 0; x < W; ++x) {
        const float d = drow[x];
        if (!IsValidDepth(d) || d < dmin || d > dmax) continue;
        const Vec3f ray = R_wc * Vec3f((x - cx) / fx, (float(y) - cy) / fy, 1.0f);
        for (int s = 0; s < samples; ++s) {
          const float z = std::max(dmin, d - trunc + 2.0f * trunc * s / float(samples - 1));
          const Vec3f p = t_wc + ray * z;
          const uint64_t key = PackBlock(FloorToInt(p.x() / bs), FloorToInt(p.y() / bs), FloorToInt(p.z() / bs));
          if (key != last[size_t(s)]) {
            set.Insert(key);
            last[size_t(s)] = key;
          }
        }
      }
    }
  });
  internal::KeySet& touched_keys = touched_local[0];
  for (size_t t = 1; t < touched_local.size(); ++t) {
    touched_local[t].ForEach([&](uint64_t k) { touched_keys.Insert(k); });
  }

  IntegrateStats stats;
  stats.blocks_touched = touched_keys.size();
  std::vector<BlockIndex> fresh;
  std::vector<std::pair<BlockIndex, int>> existing;  // with their slots
  touched_keys.ForEach([&](uint64_t k) {
    const BlockIndex b = UnpackBlock(k);
    const int32_t slot = blocks_.Find(b);
    if (slot >= 0) {
      existing.emplace_back(b, slot);
    } else {
      fresh.push_back(b);
    }
  });

  // 2. The memory budget. Ties in distance go by block index, so the result
  // does not depend on hash order.
  const Vec3f cam = t_wc;
  auto dist2 = [&](const BlockIndex& b) {
    const Vec3f c((b.x + 0.5f) * bs, (b.y + 0.5f) * bs, (b.z + 0.5f) * bs);
    return (c - cam).squaredNorm();
  };
  if (options_.max_blocks > 0 && blocks_.size() + fresh.size() > size_t(options_.max_blocks)) {
    size_t need = blocks_.size() + fresh.size() - size_t(options_.max_blocks);
    if (options_.budget_policy == BudgetPolicy::kEvictFarthest) {
      std::vector<std::pair<float, BlockIndex>> candidates;
      for (size_t slot = 0; slot < slot_state_.size(); ++slot) {
        if (slot_state_[slot] == kSlotFree) continue;
        const BlockIndex& b = slot_block_[slot];
        if (!touched_keys.Contains(PackBlock(b.x, b.y, b.z))) candidates.emplace_back(dist2(b), b);
      }
      const size_t n = std::min(need, candidates.size());
      std::partial_sort(candidates.begin(), candidates.begin() + n, candidates.end(), [](const auto& a, const auto& b) {
        return a.first != b.first ? a.first > b.first : a.second < b.second;
      });
      for (size_t i = 0; i < n; ++i) RemoveBlock(candidates[i].second);
      stats.blocks_evicted = n;
      need -= n;
    }
    if (need > 0) {
      // Keep the blocks nearest the camera; refuse the farthest.
      std::sort(fresh.begin(), fresh.end(), [&](const BlockIndex& a, const BlockIndex& b) {
        const float da = dist2(a), db = dist2(b);
        return da != db ? da < db : a < b;
      });
      stats.blocks_refused = need;
      fresh.resize(fresh.size() - need);
    }
  }
  // Slots of existing blocks stay valid: eviction only removed untouched ones.
  for (const BlockIndex& b : fresh) existing.emplace_back(b, AllocateBlock(b));
  stats.blocks_allocated = fresh.size();

  // 3. Update every voxel of the band's blocks, blocks handed out in chunks.
  // (Pointers into the pool are taken after every allocation.) The blocks
  // go in key order (x, then y, then z), not hash order: neighbouring work
  // items project to nearby pixels, so depth and colour reads stay in cache.
  // The order changes no voxel: each is updated once, on its own.
  std::vector<std::pair<uint64_t, int>> work;
  work.reserve(existing.size());
  for (const auto& e : existing) work.emplace_back(PackBlock(e.first.x, e.first.y, e.first.z), e.second);
  std::sort(work.begin(), work.end());
  const Eigen::Matrix3f R_cw = R_wc.transpose();
  const Vec3f t_cw = -(R_cw * t_wc);
  FrameView frame;
  frame.R_cw = R_cw;
  frame.t_cw = t_cw;
  frame.fx = fx;
  frame.fy = fy;
  frame.cx = cx;
  frame.cy = cy;
  frame.width = W;
  frame.height = H;
  frame.voxel_size = vs;
  frame.block_size = bs;
  frame.min_depth = dmin;
  frame.max_depth = dmax;
  frame.truncation = trunc;
  frame.max_weight = options_.max_weight;
  frame.depth = depth.data();
  frame.color = color ? color->data() : nullptr;
  // Each block also updates the halos that hold its first voxel layers
  // (no other block writes those entries) and marks the blocks whose
  // meshes read its voxels (MarkMeshDirty's; flags are only ever set).
  ParallelChunks(work.size(), threads, 16, [&](size_t, size_t i0, size_t i1) {
    for (size_t i = i0; i < i1; ++i) {
      const BlockIndex b = UnpackBlock(work[i].first);
      int32_t before[8];
      float* halo[8] = {};
      for (int d = 1; d < 8; ++d) {
        before[d] = blocks_.Find({b.x - (d & 1), b.y - ((d >> 1) & 1), b.z - ((d >> 2) & 1)});
        if (before[d] >= 0) halo[d] = MarchSlot(before[d]);
      }
#if defined(__x86_64__)
      const bool changed = UseAvx2()
                               ? IntegrateBlockAvx2(frame, b, Slot(work[i].second), MarchSlot(work[i].second), halo)
                               : IntegrateBlock(frame, b, Slot(work[i].second), MarchSlot(work[i].second), halo);
#else
      const bool changed = IntegrateBlock(frame, b, Slot(work[i].second), MarchSlot(work[i].second), halo);
#endif
      if (!changed) continue;
      __atomic_store_n(&slot_state_[size_t(work[i].second)], uint8_t(kSlotMeshDirty), __ATOMIC_RELAXED);
      for (int d = 1; d < 8; ++d) {
        if (before[d] >= 0)
          __atomic_store_n(&slot_state_[size_t(before[d])], uint8_t(kSlotMeshDirty), __ATOMIC_RELAXED);
      }
    }
  });
  return stats;
}

namespace {

// The ray-cast's per-ray state, one ray per lane.
// Voxel lookups for ray-casting and sampling, with small caches of blocks
// and superblocks looked up (neighbouring rays cross the same blocks). The
// caches are direct-mapped by the low two bits of the index on each axis, so
// the 2x2x2 blocks a trilinear sample can touch never evict each other.
// The march reads the map's ray-cast copy of the distances (march_sdf_:
// NaN = unobserved); colour and normals read the voxels.
class VoxelReader {
 public:
  VoxelReader(const internal::BlockHashMap& blocks, const internal::BlockHashMap& superblocks, const Voxel* pool,
              const float* march)
      : blocks_(blocks), superblocks_(superblocks), pool_(pool), march_(march) {}

  // Pool slot of block b, or -1 when it is not allocated.
  int32_t SlotOf(const BlockIndex& b) {
    Entry& e = block_cache_[CacheSlot(b)];
    if (!(e.index == b)) {
      e.slot = blocks_.Find(b);
      e.index = b;
    }
    return e.slot;
  }
  const Voxel* Block(const BlockIndex& b) {
    const int32_t slot = SlotOf(b);
    return slot < 0 ? nullptr : pool_ + size_t(slot) * kVoxelsPerBlock;
  }
  // The block's ray-cast distances, or nullptr when it is not allocated.
  const float* MarchBlock(const BlockIndex& b) {
    const int32_t slot = SlotOf(b);
    return slot < 0 ? nullptr : march_ + size_t(slot) * kMarchPerBlock;
  }
  bool SuperblockEmpty(const BlockIndex& s) {
    Entry& e = super_cache_[CacheSlot(s)];
    if (!(e.index == s)) {
      e.slot = superblocks_.Find(s);
      e.index = s;
    }
    return e.slot < 0;
  }
  // The ray-cast distance of a voxel (global voxel coordinates): NaN where
  // it is unobserved or its block unallocated.
  float MarchAt(int gx, int gy, int gz) {
    const float* blk = MarchBlock({gx >> 3, gy >> 3, gz >> 3});
    return blk ? blk[MarchIndex(gx & 7, gy & 7, gz & 7)] : kUnobserved;
  }
  // The same cell's voxels; false where one is unallocated or unobserved.
  bool Corners(int x0, int y0, int z0, const Voxel* corner[8]) {
    const int lx = x0 & 7, ly = y0 & 7, lz = z0 & 7;
    const BlockIndex b0{x0 >> 3, y0 >> 3, z0 >> 3};
    const Voxel* blk0 = Block(b0);
    if (!blk0) return false;
    if (lx < 7 && ly < 7 && lz < 7) {
      const Voxel* base = blk0 + VoxelLinearIndex(lx, ly, lz);
      for (int k = 0; k < 8; ++k) corner[k] = base + VoxelLinearIndex(k & 1, (k >> 1) & 1, (k >> 2) & 1);
    } else {
      const Voxel* blk[8];
      if (!CellBlocks(b0, lx, ly, lz, blk0, blk, [this](const BlockIndex& b) { return Block(b); })) return false;
      for (int k = 0; k < 8; ++k) {
        corner[k] = blk[k] + VoxelLinearIndex((lx + (k & 1)) & 7, (ly + ((k >> 1) & 1)) & 7, (lz + ((k >> 2) & 1)) & 7);
      }
    }
    bool observed = true;
    for (int k = 0; k < 8; ++k) observed &= !(corner[k]->weight <= 0);
    return observed;
  }
  // Starts fetching the voxels Sample(g) reads (those in its first block).
  void PrefetchCell(const Vec3f& g) {
    const int x0 = FloorToInt(g.x()), y0 = FloorToInt(g.y()), z0 = FloorToInt(g.z());
    const Voxel* blk = Block({x0 >> 3, y0 >> 3, z0 >> 3});
    if (!blk) return;
    const int lx = x0 & 7, ly = std::min(y0 & 7, 6), lz = std::min(z0 & 7, 6);
    for (int k = 0; k < 4; ++k) {
      const Voxel* row = blk + VoxelLinearIndex(lx, ly + (k & 1), lz + (k >> 1));
      __builtin_prefetch(row);
      __builtin_prefetch(reinterpret_cast<const char*>(row) + 2 * sizeof(Voxel) - 1);
    }
  }
  // Sample's colour, as a packet of (r, g, b, -): each lane sums the same
  // products in the same order as Sample's scalar sums.
  bool SampleColor(const Vec3f& g, F4* rgb) {
    const int x0 = FloorToInt(g.x()), y0 = FloorToInt(g.y()), z0 = FloorToInt(g.z());
    const float ax = g.x() - x0, ay = g.y() - y0, az = g.z() - z0;
    const Voxel* corner[8];
    if (!Corners(x0, y0, z0, corner)) return false;
    const float wx[2] = {1 - ax, ax}, wy[2] = {1 - ay, ay}, wz[2] = {1 - az, az};
    F4 sum = Splat(0.0f);
    for (int k = 0; k < 8; ++k) {
      const Voxel* v = corner[k];
      const float w = wx[k & 1] * wy[(k >> 1) & 1] * wz[(k >> 2) & 1];
      const I4 c = {v->r, v->g, v->b, 0};
      sum += Splat(w) * __builtin_convertvector(c, F4);
    }
    *rgb = sum;
    return true;
  }
  // Trilinear sdf (and colour, where rgb is given) at grid coordinates
  // g = p / voxel - 0.5; false where one of the 8 voxels is unallocated or
  // unobserved.
  bool Sample(const Vec3f& g, float* sdf, Vec3f* rgb) {
    const int x0 = FloorToInt(g.x()), y0 = FloorToInt(g.y()), z0 = FloorToInt(g.z());
    const float ax = g.x() - x0, ay = g.y() - y0, az = g.z() - z0;
    const Voxel* corner[8];
    if (!Corners(x0, y0, z0, corner)) return false;
    // Weights and sums in the same order as ever: (wx * wy) * wz, k = 0..7.
    const float wx[2] = {1 - ax, ax}, wy[2] = {1 - ay, ay}, wz[2] = {1 - az, az};
    float s = 0, cr = 0, cg = 0, cb = 0;
    for (int k = 0; k < 8; ++k) {
      const Voxel* v = corner[k];
      const float w = wx[k & 1] * wy[(k >> 1) & 1] * wz[(k >> 2) & 1];
      s += w * v->sdf;
      if (rgb) {
        cr += w * float(v->r);
        cg += w * float(v->g);
        cb += w * float(v->b);
      }
    }
    *sdf = s;
    if (rgb) *rgb = Vec3f(cr, cg, cb);
    return true;
  }

 private:
  // An index no block has (indices stay within +-2^20), so empty entries
  // never match.
  static constexpr int32_t kNoIndex = INT32_MIN;
  struct Entry {
    BlockIndex index{kNoIndex, kNoIndex, kNoIndex};
    int32_t slot = -1;
  };
  static int CacheSlot(const BlockIndex& b) { return (b.x & 3) | ((b.y & 3) << 2) | ((b.z & 3) << 4); }
  // The blocks of the 8 corners of a cell that straddles blocks (local
  // corner (lx, ly, lz) at index 7 on some axis): the cell reaches into the
  // next block along each such axis; corners whose offsets stay inside
  // share a block already looked up (k & reach < k). False where one is
  // unallocated.
  template <typename T, typename Lookup>
  static bool CellBlocks(const BlockIndex& b0, int lx, int ly, int lz, const T* blk0, const T* blk[8],
                         Lookup&& lookup) {
    const int reach = (lx == 7) | ((ly == 7) << 1) | ((lz == 7) << 2);
    blk[0] = blk0;
    for (int k = 1; k < 8; ++k) {
      const int inside = k & reach;
      if (inside != k) {
        blk[k] = blk[inside];
      } else {
        blk[k] = lookup(BlockIndex{b0.x + (k & 1), b0.y + ((k >> 1) & 1), b0.z + ((k >> 2) & 1)});
        if (!blk[k]) return false;
      }
    }
    return true;
  }

  const internal::BlockHashMap& blocks_;
  const internal::BlockHashMap& superblocks_;
  const Voxel* pool_;
  const float* march_;
  Entry block_cache_[64], super_cache_[64];
};

}  // namespace

namespace {

// What the march of one ray-cast needs (TsdfMap::Raycast).
struct MarchView {
  Vec3f o;  // camera centre (world)
  Eigen::Matrix3f R;
  float fy, cy, voxel_size, block_size, truncation, max_depth;
  bool color, normals;
  const float* ray_x;       // per pixel column: (x - cx) / fx
  const float* tile_start;  // per tile: where its rays start (kNone: no block covers it)
  int width, height, tiles_x, tile;
  float none;
  RaycastResult* out;
};

#include "raycast_march.h"  // MarchTileRows, in the default target

#if defined(__x86_64__)
#pragma GCC push_options
#pragma GCC target("avx2")
namespace avx2 {
#include "raycast_march.h"
}  // namespace avx2
#pragma GCC pop_options
#endif

void MarchTileRowsSse(const MarchView& m, VoxelReader& reader, size_t ty0, size_t ty1) {
  MarchTileRows<F4>(m, reader, ty0, ty1);
}
#if defined(__x86_64__)
__attribute__((target("avx2"))) void MarchTileRowsAvx2(const MarchView& m, VoxelReader& reader, size_t ty0,
                                                       size_t ty1) {
  avx2::MarchTileRows<F8>(m, reader, ty0, ty1);
}
#endif

}  // namespace

bool TsdfMap::InterpolateSdf(const Eigen::Vector3f& p, float* sdf) const {
  VoxelReader reader(blocks_, superblocks_, pool_.data(), march_sdf_.data());
  return reader.Sample(p / options_.voxel_size_m - Vec3f::Constant(0.5f), sdf, nullptr);
}

StatusOr<RaycastResult> TsdfMap::Raycast(const PinholeCamera& camera, const SE3& T_world_cam,
                                         const RaycastOptions& ro) const {
  TANDEM_RETURN_IF_ERROR(camera.Validate());
  if (!FinitePose(T_world_cam)) return InvalidArgument("camera pose is not finite");
  if (!(ro.min_depth_m > 0 && ro.max_depth_m > ro.min_depth_m)) {
    return InvalidArgument("ray-cast depth range needs 0 < min_depth_m < max_depth_m");
  }
  const int W = camera.width, H = camera.height;
  RaycastResult out;
  out.depth = DepthMap(W, H, 0.0f);
  if (ro.compute_color) out.color = ImageRgb(W, H);
  if (ro.compute_normals) out.normals_world = Image<Vec3f>(W, H, Vec3f::Zero());
  if (blocks_.empty()) return out;
  const float vs = options_.voxel_size_m, bs = options_.block_size_m();
  const float trunc = options_.truncation_m;
  const Eigen::Matrix3f R = T_world_cam.rotation().cast<float>();
  const Vec3f o = T_world_cam.translation().cast<float>();
  const float fx = float(camera.fx), fy = float(camera.fy), cx = float(camera.cx), cy = float(camera.cy);
  std::vector<float> ray_x(static_cast<size_t>(W));
  for (int x = 0; x < W; ++x) ray_x[size_t(x)] = (x - cx) / fx;

  // Where rays can first meet an allocated block: per tile of pixels, a
  // lower bound of the depth (t along these rays is z-depth) at which any
  // of its rays enters any block whose projection may cover it. A ray starts
  // a little before that, in empty space: marching from min_depth_m would
  // cross only empty blocks up to there and enter the first block at the
  // same face, so the result is the same; rays of tiles no block covers are
  // skipped. Per block and tile the bound is the larger of the block's
  // nearest corner depth and, per axis whose slab does not hold the camera,
  // the depth at which the tile's rays can first reach the slab's near face:
  // its distance over the largest component of their directions towards it
  // (an affine function of the pixel, largest at a corner pixel of the tile).
  constexpr int kTile = 4;
  const int tiles_x = (W + kTile - 1) / kTile, tiles_y = (H + kTile - 1) / kTile;
  const float kNone = std::numeric_limits<float>::infinity();
  const int threads = ResolveThreads(options_.num_threads);
  std::vector<std::vector<float>> tile_z(static_cast<size_t>(threads));
  const Eigen::Matrix3f R_cw = R.transpose();
  // Directions (world, per unit of depth) at the tiles' corner pixels:
  // col_dir[2 tx + i] + row_dir[2 ty + j] for the first (0) / last (1)
  // column and row of tile (tx, ty).
  std::vector<Vec3f> col_dir(2 * size_t(tiles_x)), row_dir(2 * size_t(tiles_y));
  for (int tx = 0; tx < tiles_x; ++tx) {
    const int x0 = tx * kTile, x1 = std::min(W, x0 + kTile) - 1;
    col_dir[2 * size_t(tx)] = R.col(0) * ray_x[size_t(x0)];
    col_dir[2 * size_t(tx) + 1] = R.col(0) * ray_x[size_t(x1)];
  }
  for (int ty = 0; ty < tiles_y; ++ty) {
    const int y0 = ty * kTile, y1 = std::min(H, y0 + kTile) - 1;
    row_dir[2 * size_t(ty)] = R.col(1) * ((y0 - cy) / fy) + R.col(2);
    row_dir[2 * size_t(ty) + 1] = R.col(1) * ((y1 - cy) / fy) + R.col(2);
  }
  // Only components of at least kMinToward (away: at most -kMinToward) count:
  // the bound's rounding then stays far below the start margin at any depth.
  constexpr float kMinToward = 0.05f;
  const size_t workers = ParallelChunks(slot_state_.size(), threads, 256, [&](size_t worker, size_t s0, size_t s1) {
    std::vector<float>& tz = tile_z[worker];
    if (tz.empty()) tz.assign(size_t(tiles_x) * size_t(tiles_y), kNone);
    for (size_t slot = s0; slot < s1; ++slot) {
      if (slot_state_[slot] == kSlotFree) continue;
      const BlockIndex& b = slot_block_[slot];
      const Vec3f corner0 = R_cw * (Vec3f(b.x * bs, b.y * bs, b.z * bs) - o);
      Vec3f pc[8];  // the corners in the camera frame
      float z_min = kNone, z_max = -kNone;
      for (int k = 0; k < 8; ++k) {
        pc[k] = corner0 + R_cw.col(0) * ((k & 1) * bs) + R_cw.col(1) * (((k >> 1) & 1) * bs) +
                R_cw.col(2) * (((k >> 2) & 1) * bs);
        z_min = std::min(z_min, pc[k].z());
        z_max = std::max(z_max, pc[k].z());
      }
      if (z_max < ro.min_depth_m || z_min >= ro.max_depth_m) continue;  // never reached by the march
      // The tiles its projection may cover: the bounding box of the corners
      // of its part at depth >= min_depth_m (what rays can reach; the box
      // clipped there is convex, so its projection lies in that box): the
      // box's corners at that depth or beyond and, for a box across that
      // plane, where its edges cross it.
      float u_min = kNone, u_max = -kNone, v_min = kNone, v_max = -kNone;
      auto cover = [&](const Vec3f& p) {
        constexpr float kFar = 1e7f;  // pixels; clamped before the int conversion below
        const float u = std::clamp(fx * p.x() / p.z() + cx, -kFar, kFar);
        const float v = std::clamp(fy * p.y() / p.z() + cy, -kFar, kFar);
        u_min = std::min(u_min, u);
        u_max = std::max(u_max, u);
        v_min = std::min(v_min, v);
        v_max = std::max(v_max, v);
      };
      const float zc = ro.min_depth_m;
      for (int k = 0; k < 8; ++k) {
        if (pc[k].z() >= zc) cover(pc[k]);
      }
      if (z_min < zc) {
        for (int k = 0; k < 8; ++k) {
          for (int bit = 1; bit < 8; bit <<= 1) {
            if (k & bit) continue;
            const Vec3f &a = pc[k], &e = pc[k | bit];
            if ((a.z() < zc) == (e.z() < zc)) continue;
            Vec3f p = a + (e - a) * ((zc - a.z()) / (e.z() - a.z()));
            p.z() = zc;
            cover(p);
          }
        }
      }
      if (!(u_min <= u_max) || u_max < -1.0f || v_max < -1.0f || u_min > float(W) || v_min > float(H)) continue;
      const int tx0 = std::max(0, int(std::floor(u_min)) - 1) / kTile;
      const int tx1 = std::min(W - 1, int(std::ceil(u_max)) + 1) / kTile;
      const int ty0 = std::max(0, int(std::floor(v_min)) - 1) / kTile;
      const int ty1 = std::min(H - 1, int(std::ceil(v_max)) + 1) / kTile;
      // The slabs' near faces, per axis: distance from the camera and the
      // direction sign towards them (0: the camera is inside the slab).
      float face_dist[3], toward[3];
      const int bi[3] = {b.x, b.y, b.z};
      for (int a = 0; a < 3; ++a) {
        const float lo = bi[a] * bs, hi = (bi[a] + 1) * bs;
        face_dist[a] = o[a] < lo ? lo - o[a] : o[a] > hi ? o[a] - hi : 0.0f;
        toward[a] = o[a] < lo ? 1.0f : o[a] > hi ? -1.0f : 0.0f;
      }
      for (int ty = ty0; ty <= ty1; ++ty) {
        for (int tx = tx0; tx <= tx1; ++tx) {
          float bound = z_min;
          for (int a = 0; a < 3; ++a) {
            if (toward[a] == 0.0f) continue;
            const float c0 = col_dir[2 * size_t(tx)][a], c1 = col_dir[2 * size_t(tx) + 1][a];
            const float r0 = row_dir[2 * size_t(ty)][a], r1 = row_dir[2 * size_t(ty) + 1][a];
            const float most = std::max(std::max(toward[a] * (c0 + r0), toward[a] * (c1 + r0)),
                                        std::max(toward[a] * (c0 + r1), toward[a] * (c1 + r1)));
            if (most >= kMinToward) bound = std::max(bound, face_dist[a] / most);
            if (most <= -kMinToward) bound = kNone;  // every ray moves away from the slab: none meets the block
          }
          float& t = tz[size_t(ty) * size_t(tiles_x) + size_t(tx)];
          t = std::min(t, bound);
        }
      }
    }
  });
  std::vector<float> tile_start(size_t(tiles_x) * size_t(tiles_y), kNone);
  for (size_t w = 0; w < workers; ++w) {
    if (tile_z[w].empty()) continue;
    for (size_t i = 0; i < tile_start.size(); ++i) tile_start[i] = std::min(tile_start[i], tile_z[w][i]);
  }
  // A little before the bound (kRayStartMargin blocks, far above float
  // rounding at any depth the march reaches).
  for (float& t : tile_start) t = t == kNone ? kNone : std::max(ro.min_depth_m, t - kRayStartMargin * bs);
  if (ro.start_at_min_depth) std::fill(tile_start.begin(), tile_start.end(), ro.min_depth_m);

  // The march (MarchTileRows, raycast_march.h) per tile row: 8-lane
  // packets where the CPU has AVX2, else 4 (SSE).
  SyncMarchSdf();
  MarchView view;
  view.o = o;
  view.R = R;
  view.fy = fy;
  view.cy = cy;
  view.voxel_size = vs;
  view.block_size = bs;
  view.truncation = trunc;
  view.max_depth = ro.max_depth_m;
  view.color = ro.compute_color;
  view.normals = ro.compute_normals;
  view.ray_x = ray_x.data();
  view.tile_start = tile_start.data();
  view.width = W;
  view.height = H;
  view.tiles_x = tiles_x;
  view.tile = kTile;
  view.none = kNone;
  view.out = &out;
  ParallelChunks(size_t(tiles_y), threads, 1, [&](size_t, size_t ty0, size_t ty1) {
    VoxelReader reader(blocks_, superblocks_, pool_.data(), march_sdf_.data());
#if defined(__x86_64__)
    if (UseAvx2()) {
      MarchTileRowsAvx2(view, reader, ty0, ty1);
      return;
    }
#endif
    MarchTileRowsSse(view, reader, ty0, ty1);
  });
  return out;
}

TriangleMesh TsdfMap::MeshBlock(const BlockIndex& b) const {
  TriangleMesh mesh;
  // Voxels of this block and its +x/+y/+z neighbours (cubes at the border).
  const Voxel* nb[8];
  for (int k = 0; k < 8; ++k) nb[k] = FindBlock({b.x + (k & 1), b.y + ((k >> 1) & 1), b.z + ((k >> 2) & 1)});
  if (!nb[0]) return mesh;
  // The (kBlockSize + 1)^3 corner voxels this block's cubes read, gathered
  // once; nullptr where unallocated or unobserved.
  constexpr int kE = kBlockSize + 1;
  const Voxel* corner_voxel[kE * kE * kE];
  bool any_inside = false, any_outside = false;
  for (int z = 0, i = 0; z < kE; ++z) {
    for (int y = 0; y < kE; ++y) {
      for (int x = 0; x < kE; ++x, ++i) {
        const int k = (x >= kBlockSize) | ((y >= kBlockSize) << 1) | ((z >= kBlockSize) << 2);
        const Voxel* v =
            nb[k] ? &nb[k][VoxelLinearIndex(x & (kBlockSize - 1), y & (kBlockSize - 1), z & (kBlockSize - 1))]
                  : nullptr;
        if (v && !(v->weight > 0)) v = nullptr;
        if (v) (v->sdf < 0 ? any_inside : any_outside) = true;
        corner_voxel[i] = v;
      }
    }
  }
  if (!any_inside || !any_outside) return mesh;  // every cube's mask is 0 or 255
  const float vs = options_.voxel_size_m;
  const int gx0 = b.x * kBlockSize, gy0 = b.y * kBlockSize, gz0 = b.z * kBlockSize;
  // Vertex per (edge start voxel, axis), shared by the cubes of this block.
  int edge_vertex[kE * kE * kE * 3];
  std::fill(std::begin(edge_vertex), std::end(edge_vertex), -1);
  const auto& cases = CubeCases();
  for (int z = 0; z < kBlockSize; ++z) {
    for (int y = 0; y < kBlockSize; ++y) {
      for (int x = 0; x < kBlockSize; ++x) {
        const Voxel* c[8];
        int mask = 0;
        bool ok = true;
        for (int k = 0; k < 8 && ok; ++k) {
          c[k] = corner_voxel[((z + ((k >> 2) & 1)) * kE + y + ((k >> 1) & 1)) * kE + x + (k & 1)];
          ok = c[k] != nullptr;
          if (ok && c[k]->sdf < 0) mask |= 1 << k;
        }
        if (!ok || mask == 0 || mask == 255) continue;
        const CubeCase& cc = cases[mask];
        for (int t = 0; t < cc.num_triangles; ++t) {
          Eigen::Vector3i tri;
          for (int j = 0; j < 3; ++j) {
            const int e = cc.edges[t][j];
            const int a = kEdgeCorners[e][0], bb = kEdgeCorners[e][1];
            const int sx = x + (a & 1), sy = y + ((a >> 1) & 1), sz = z + ((a >> 2) & 1);
            const int axis = e / 4;
            int& vid = edge_vertex[((size_t(sz) * kE + sy) * kE + sx) * 3 + axis];
            if (vid < 0) {
              const float sa = c[a]->sdf, sb = c[bb]->sdf;
              const float alpha = sa / (sa - sb);
              // From global voxel coordinates, so a neighbouring block that
              // computes the same border vertex gets bit-identical numbers.
              Vec3f p((gx0 + sx + 0.5f) * vs, (gy0 + sy + 0.5f) * vs, (gz0 + sz + 0.5f) * vs);
              p[axis] += alpha * vs;
              vid = int(mesh.vertices.size());
              mesh.vertices.push_back(p);
              auto mix = [alpha](uint8_t u, uint8_t w) { return uint8_t(std::lround(u + alpha * (float(w) - u))); };
              mesh.colors.push_back(Rgb8{mix(c[a]->r, c[bb]->r), mix(c[a]->g, c[bb]->g), mix(c[a]->b, c[bb]->b)});
            }
            tri[j] = vid;
          }
          mesh.triangles.push_back(tri);
        }
      }
    }
  }
  return mesh;
}

size_t TsdfMap::UpdateMesh() {
  std::vector<BlockIndex> dirty;
  std::vector<int> dirty_slots;
  for (size_t slot = 0; slot < slot_state_.size(); ++slot) {
    if (slot_state_[slot] == kSlotMeshDirty) {
      dirty.push_back(slot_block_[slot]);
      dirty_slots.push_back(int(slot));
    }
  }
  std::vector<BlockIndex> removed;
  for (const auto& kv : meshes_) {
    if (kv.second.version == UINT64_MAX) removed.push_back(kv.first);
  }
  if (dirty.empty() && removed.empty()) return 0;
  ++generation_;
  std::vector<TriangleMesh> results(dirty.size());
  ParallelChunks(dirty.size(), options_.num_threads, 16, [&](size_t, size_t i0, size_t i1) {
    for (size_t i = i0; i < i1; ++i) results[i] = MeshBlock(dirty[i]);
  });
  for (const BlockIndex& b : removed) {
    internal::StoredMesh& m = meshes_[b];
    m.Clear();
    m.version = generation_;
  }
  for (size_t i = 0; i < dirty.size(); ++i) {
    slot_state_[dirty_slots[i]] = kSlotClean;
    auto it = meshes_.find(dirty[i]);
    // A block that never had a surface and still has none is not news.
    if (results[i].empty() && (it == meshes_.end() || it->second.empty())) continue;
    internal::StoredMesh& m = it == meshes_.end() ? meshes_[dirty[i]] : it->second;
    m.Clear();
    m.version = generation_;
    m.mesh = std::move(results[i]);
  }
  return dirty.size() + removed.size();
}

namespace internal {

TriangleMesh StoredMesh::Materialize() const {
  if (!chunk) return mesh;
  TriangleMesh m;
  m.vertices.resize(num_vertices);
  m.colors.resize(num_vertices);
  m.triangles.resize(num_triangles);
  static_assert(sizeof(Eigen::Vector3f) == 3 * sizeof(float) && sizeof(Rgb8) == 3 &&
                    sizeof(Eigen::Vector3i) == 3 * sizeof(int32_t),
                "chunk arrays are copied as packed triples");
  if (num_vertices > 0) {
    std::memcpy(m.vertices.data()->data(), chunk->vertices + 3 * size_t(first_vertex),
                3 * size_t(num_vertices) * sizeof(float));
    std::memcpy(static_cast<void*>(m.colors.data()), chunk->colors + 3 * size_t(first_vertex),
                3 * size_t(num_vertices));
  }
  if (num_triangles > 0) {
    std::memcpy(m.triangles.data()->data(), chunk->triangles + 3 * size_t(first_triangle),
                3 * size_t(num_triangles) * sizeof(int32_t));
  }
  return m;
}

MeshDelta MeshStoreChangesSince(const MeshStore& store, uint64_t generation, uint64_t since) {
  MeshDelta d;
  d.generation = generation;
  std::vector<std::pair<BlockIndex, const StoredMesh*>> picked;
  for (const auto& kv : store) {
    const StoredMesh& m = kv.second;
    if (m.version == UINT64_MAX || m.version <= since) continue;
    if (since == 0 && m.empty()) continue;
    picked.emplace_back(kv.first, &m);
  }
  std::sort(picked.begin(), picked.end(),
            [](const std::pair<BlockIndex, const StoredMesh*>& a, const std::pair<BlockIndex, const StoredMesh*>& b) {
              return a.first < b.first;
            });
  d.blocks.resize(picked.size());
  for (size_t i = 0; i < picked.size(); ++i) {
    d.blocks[i].index = picked[i].first;
    d.blocks[i].version = picked[i].second->version;
    d.blocks[i].mesh = picked[i].second->Materialize();
  }
  return d;
}

TriangleMesh MeshStoreExtract(const MeshStore& store) {
  std::vector<BlockIndex> order;
  for (const auto& kv : store) {
    if (kv.second.version != UINT64_MAX && !kv.second.empty()) order.push_back(kv.first);
  }
  std::sort(order.begin(), order.end());
  // Reserved up front: TriangleMesh::Append reserves exactly what it needs,
  // which would reallocate (and copy everything so far) at every block.
  size_t nv = 0, nt = 0;
  for (const BlockIndex& b : order) {
    const StoredMesh& m = store.at(b);
    nv += m.chunk ? m.num_vertices : m.mesh.vertices.size();
    nt += m.chunk ? m.num_triangles : m.mesh.triangles.size();
  }
  TriangleMesh out;
  out.vertices.reserve(nv);
  out.colors.reserve(nv);
  out.triangles.reserve(nt);
  for (const BlockIndex& b : order) {
    const StoredMesh& m = store.at(b);
    if (m.chunk) {
      out.Append(m.Materialize());
    } else {
      out.Append(m.mesh);
    }
  }
  return out;
}

}  // namespace internal

MeshDelta TsdfMap::MeshChangesSince(uint64_t since) const {
  return internal::MeshStoreChangesSince(meshes_, generation_, since);
}

TriangleMesh TsdfMap::ExtractMesh() const { return internal::MeshStoreExtract(meshes_); }

// ---------------------------------------------------------------- files ----
//
// Version 2 (written): header (magic, version, options, block count,
// payload size, compressed size), the payload deflated with zlib, then a
// CRC-32 of everything before it. The payload holds the blocks in index
// order; each is its index (3 x int32), a 512-bit mask of the voxels that
// are not all zero bytes (voxels never observed are), then those voxels'
// sdf values, their weights and their colour bytes (r, g, b, pad) as three
// runs: like fields side by side deflate better. Version 1 (read): the
// same header without the two sizes, then every block raw.

namespace {
constexpr char kMagic[8] = {'T', 'N', 'D', 'M', 'T', 'S', 'D', 'F'};
constexpr uint32_t kFormatVersion = 2;
constexpr size_t kMaskBytes = kVoxelsPerBlock / 8;
// Magic, version, 5 floats of options, max_blocks, budget policy, block count.
constexpr size_t kHeaderBytes = 8 + 4 + 5 * 4 + 4 + 4 + 8;

template <typename T>
void Put(std::string* s, const T& v) {
  s->append(reinterpret_cast<const char*>(&v), sizeof(T));
}
template <typename T>
bool Take(const std::string& s, size_t* pos, T* v) {
  if (*pos + sizeof(T) > s.size()) return false;
  std::memcpy(v, s.data() + *pos, sizeof(T));
  *pos += sizeof(T);
  return true;
}

bool AllZero(const Voxel& v) {
  static const Voxel kZero{};
  return std::memcmp(&v, &kZero, sizeof(Voxel)) == 0;
}

// Appends one block's payload record.
void PutBlock(std::string* out, const BlockIndex& b, const Voxel* voxels) {
  Put(out, b.x);
  Put(out, b.y);
  Put(out, b.z);
  uint8_t mask[kMaskBytes] = {};
  for (int i = 0; i < kVoxelsPerBlock; ++i) {
    if (!AllZero(voxels[i])) mask[i / 8] |= uint8_t(1u << (i % 8));
  }
  out->append(reinterpret_cast<const char*>(mask), kMaskBytes);
  int n = 0;
  for (size_t i = 0; i < kMaskBytes; ++i) n += __builtin_popcount(mask[i]);
  const size_t at = out->size();
  out->resize(at + 12 * size_t(n));
  char* sdf = &(*out)[at];
  char* weight = sdf + 4 * size_t(n);
  char* colour = weight + 4 * size_t(n);
  for (int i = 0, j = 0; i < kVoxelsPerBlock; ++i) {
    if (!(mask[i / 8] >> (i % 8) & 1)) continue;
    std::memcpy(sdf + 4 * j, &voxels[i].sdf, 4);
    std::memcpy(weight + 4 * j, &voxels[i].weight, 4);
    std::memcpy(colour + 4 * j, &voxels[i].r, 4);
    ++j;
  }
}
static_assert(offsetof(Voxel, pad) == offsetof(Voxel, r) + 3, "colour bytes r, g, b, pad are adjacent");

// Reads one block's record at *pos into voxels (cleared); false when the
// payload ends inside it.
bool TakeBlockVoxels(const std::string& payload, size_t* pos, Voxel* voxels) {
  if (payload.size() - *pos < kMaskBytes) return false;
  const auto* mask = reinterpret_cast<const uint8_t*>(payload.data() + *pos);
  *pos += kMaskBytes;
  int n = 0;
  for (size_t i = 0; i < kMaskBytes; ++i) n += __builtin_popcount(mask[i]);
  if ((payload.size() - *pos) / 12 < size_t(n)) return false;
  const char* sdf = payload.data() + *pos;
  const char* weight = sdf + 4 * size_t(n);
  const char* colour = weight + 4 * size_t(n);
  for (int i = 0, j = 0; i < kVoxelsPerBlock; ++i) {
    if (!(mask[i / 8] >> (i % 8) & 1)) continue;
    std::memcpy(&voxels[i].sdf, sdf + 4 * j, 4);
    std::memcpy(&voxels[i].weight, weight + 4 * j, 4);
    std::memcpy(&voxels[i].r, colour + 4 * j, 4);
    ++j;
  }
  *pos += 12 * size_t(n);
  return true;
}
}  // namespace

Status TsdfMap::Save(const std::string& path) const {
  std::string payload;
  payload.reserve(blocks_.size() * (12 + kMaskBytes + kVoxelsPerBlock * sizeof(Voxel) / 2));
  const std::vector<BlockIndex> order = BlockIndices();
  for (const BlockIndex& b : order) PutBlock(&payload, b, FindBlock(b));
  uLongf packed_size = compressBound(uLong(payload.size()));
  std::string packed(packed_size, '\0');
  // Level 1: most of the size comes from skipping unobserved voxels and
  // deflating the runs; higher levels save little more for several times
  // the time.
  if (compress2(reinterpret_cast<Bytef*>(&packed[0]), &packed_size, reinterpret_cast<const Bytef*>(payload.data()),
                uLong(payload.size()), 1) != Z_OK) {
    return Internal("cannot deflate the TSDF map");
  }
  packed.resize(packed_size);

  std::string buf;
  buf.reserve(96 + packed.size());
  buf.append(kMagic, 8);
  Put(&buf, kFormatVersion);
  Put(&buf, options_.voxel_size_m);
  Put(&buf, options_.truncation_m);
  Put(&buf, options_.max_weight);
  Put(&buf, options_.min_depth_m);
  Put(&buf, options_.max_depth_m);
  Put(&buf, int32_t(options_.max_blocks));
  Put(&buf, int32_t(options_.budget_policy));
  Put(&buf, uint64_t(order.size()));
  Put(&buf, uint64_t(payload.size()));
  Put(&buf, uint64_t(packed.size()));
  buf.append(packed);
  Put(&buf, Crc32(buf.data(), buf.size()));
  // Write to a temporary name first so a crash never leaves half a map.
  const std::string tmp = path + ".tmp";
  TANDEM_RETURN_IF_ERROR(WriteFile(tmp, buf));
  if (std::rename(tmp.c_str(), path.c_str()) != 0) return Internal("cannot rename '" + tmp + "' to '" + path + "'");
  return Status::Ok();
}

namespace {
// The header common to versions 1 and 2 (magic, version, options, block
// count) from the start of buf; *pos is left after it. The checksum is
// not checked here.
Status ParseHeader(const std::string& buf, const std::string& where, size_t* pos, uint32_t* version,
                   MapFileInfo* info) {
  if (buf.size() < 8 + 4 || std::memcmp(buf.data(), kMagic, 8) != 0) {
    return DataLoss(where + " is not a TSDF map file (bad magic)");
  }
  *pos = 8;
  TsdfOptions& o = info->options;
  int32_t max_blocks, policy;
  if (!Take(buf, pos, version)) return DataLoss(where + " is truncated");
  if (*version != 1 && *version != kFormatVersion) {
    return DataLoss(where + " has format version " + std::to_string(*version) + "; this build reads versions 1 and " +
                    std::to_string(kFormatVersion));
  }
  if (!(Take(buf, pos, &o.voxel_size_m) && Take(buf, pos, &o.truncation_m) && Take(buf, pos, &o.max_weight) &&
        Take(buf, pos, &o.min_depth_m) && Take(buf, pos, &o.max_depth_m) && Take(buf, pos, &max_blocks) &&
        Take(buf, pos, &policy) && Take(buf, pos, &info->num_blocks))) {
    return DataLoss(where + " is truncated in its header");
  }
  o.max_blocks = max_blocks;
  if (policy != int32_t(BudgetPolicy::kRefuse) && policy != int32_t(BudgetPolicy::kEvictFarthest)) {
    return DataLoss(where + " has an unknown budget policy");
  }
  o.budget_policy = BudgetPolicy(policy);
  Status valid = o.Validate();
  if (!valid.ok()) return DataLoss(where + ": " + valid.message());
  return Status::Ok();
}
}  // namespace

StatusOr<MapFileInfo> TsdfMap::ReadFileInfo(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) {
    const int err = errno;
    const std::string why = "cannot open TSDF map '" + path + "': " + std::strerror(err);
    return err == ENOENT ? NotFound(why) : Internal(why);
  }
  std::string head(kHeaderBytes, '\0');
  in.read(&head[0], std::streamsize(head.size()));
  head.resize(size_t(in.gcount()));
  MapFileInfo info;
  size_t pos = 0;
  uint32_t version = 0;
  TANDEM_RETURN_IF_ERROR(ParseHeader(head, "TSDF map '" + path + "'", &pos, &version, &info));
  return info;
}

Status TsdfMap::SetMaxBlocks(int max_blocks) {
  if (max_blocks < 0) return InvalidArgument("max_blocks must be >= 0 (0: no budget)");
  if (max_blocks > 0 && blocks_.size() > size_t(max_blocks)) {
    return FailedPrecondition("the map holds " + std::to_string(blocks_.size()) + " blocks, more than a budget of " +
                              std::to_string(max_blocks));
  }
  options_.max_blocks = max_blocks;
  return Status::Ok();
}

Status TsdfMap::SetNumThreads(int num_threads) {
  if (num_threads < 0) return InvalidArgument("num_threads must be >= 0 (0: all cores)");
  options_.num_threads = num_threads;
  return Status::Ok();
}

StatusOr<std::unique_ptr<TsdfMap>> TsdfMap::Load(const std::string& path) {
  TANDEM_ASSIGN_OR_RETURN(std::string buf, ReadFile(path));
  const std::string where = "TSDF map '" + path + "'";
  if (buf.size() < 8 + 4 + 4 || std::memcmp(buf.data(), kMagic, 8) != 0) {
    return DataLoss(where + " is not a TSDF map file (bad magic)");
  }
  uint32_t stored_crc;
  std::memcpy(&stored_crc, buf.data() + buf.size() - 4, 4);
  if (Crc32(buf.data(), buf.size() - 4) != stored_crc) return DataLoss(where + " is corrupt (checksum mismatch)");
  size_t pos = 0;
  uint32_t version = 0;
  MapFileInfo info;
  TANDEM_RETURN_IF_ERROR(ParseHeader(buf, where, &pos, &version, &info));
  const uint64_t n = info.num_blocks;
  auto map = std::unique_ptr<TsdfMap>(new TsdfMap(info.options));

  if (version == 1) {  // every block raw
    const size_t block_bytes = 12 + kVoxelsPerBlock * sizeof(Voxel);
    if (n > (buf.size() - pos) / block_bytes || pos + n * block_bytes + 4 != buf.size()) {
      return DataLoss(where + " has the wrong size for " + std::to_string(n) + " blocks");
    }
    for (uint64_t i = 0; i < n; ++i) {
      BlockIndex b;
      Take(buf, &pos, &b.x);
      Take(buf, &pos, &b.y);
      Take(buf, &pos, &b.z);
      Voxel* voxels = map->AddBlockForFill(b);
      if (!voxels) return DataLoss(where + " lists a block twice");
      std::memcpy(voxels, buf.data() + pos, kVoxelsPerBlock * sizeof(Voxel));
      pos += kVoxelsPerBlock * sizeof(Voxel);
    }
    map->SyncMarchSdf();
    return map;
  }

  uint64_t payload_size, packed_size;
  if (!(Take(buf, &pos, &payload_size) && Take(buf, &pos, &packed_size)) || packed_size != buf.size() - 4 - pos) {
    return DataLoss(where + " is truncated in its header");
  }
  // A block record is at least its index and mask; at most that and all
  // its voxels.
  constexpr uint64_t kMinRecord = 12 + kMaskBytes, kMaxRecord = kMinRecord + kVoxelsPerBlock * sizeof(Voxel);
  if (n > payload_size / kMinRecord || payload_size > n * kMaxRecord) {
    return DataLoss(where + " has the wrong payload size for " + std::to_string(n) + " blocks");
  }
  std::string payload(payload_size, '\0');
  uLongf unpacked = uLongf(payload_size);
  if (uncompress(reinterpret_cast<Bytef*>(&payload[0]), &unpacked, reinterpret_cast<const Bytef*>(buf.data() + pos),
                 uLong(packed_size)) != Z_OK ||
      unpacked != payload_size) {
    return DataLoss(where + " has a corrupt payload (inflate failed)");
  }
  size_t at = 0;
  for (uint64_t i = 0; i < n; ++i) {
    BlockIndex b;
    if (!(Take(payload, &at, &b.x) && Take(payload, &at, &b.y) && Take(payload, &at, &b.z))) {
      return DataLoss(where + " ends inside block " + std::to_string(i) + " of " + std::to_string(n));
    }
    Voxel* voxels = map->AddBlockForFill(b);
    if (!voxels) return DataLoss(where + " lists a block twice");
    if (!TakeBlockVoxels(payload, &at, voxels)) {
      return DataLoss(where + " ends inside block " + std::to_string(i) + " of " + std::to_string(n));
    }
  }
  if (at != payload.size()) return DataLoss(where + " has bytes after its last block");
  map->SyncMarchSdf();
  return map;
}

}  // namespace tandem::tsdf
