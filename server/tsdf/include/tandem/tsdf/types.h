// The voxel-hashed TSDF's basic types, shared by the CPU and CUDA paths.
//
// The world is split into blocks of kBlockSize^3 voxels (Niessner et al.
// 2013). Block (i, j, k) covers world points [i, i+1) * block_size_m along x
// (likewise y, z), with block_size_m = kBlockSize * voxel_size_m; voxel
// (a, b, c) of a block has its centre at the block origin plus
// (a + 0.5, b + 0.5, c + 0.5) * voxel_size_m.
//
// Signed distances are metric (same unit as the poses: metres or VO scale),
// positive in front of the surface (free space seen by the camera), negative
// behind it, and clamped to [-truncation, truncation].
#pragma once

#include <cstdint>
#include <functional>
#include <string>

#include <Eigen/Core>

#include "tandem/common/status.h"

#if defined(__CUDACC__)
#define TANDEM_HD __host__ __device__
#else
#define TANDEM_HD
#endif

namespace tandem::tsdf {

constexpr int kBlockSize = 8;
constexpr int kVoxelsPerBlock = kBlockSize * kBlockSize * kBlockSize;

/// Integer block coordinates.
struct BlockIndex {
  int32_t x = 0, y = 0, z = 0;
  TANDEM_HD bool operator==(const BlockIndex& o) const { return x == o.x && y == o.y && z == o.z; }
  TANDEM_HD bool operator!=(const BlockIndex& o) const { return !(*this == o); }
  TANDEM_HD bool operator<(const BlockIndex& o) const {
    return x != o.x ? x < o.x : (y != o.y ? y < o.y : z < o.z);
  }
};

/// Spatial hash of a block index (Teschner et al. primes).
TANDEM_HD inline uint32_t HashBlock(const BlockIndex& b) {
  return (static_cast<uint32_t>(b.x) * 73856093u) ^ (static_cast<uint32_t>(b.y) * 19349669u) ^
         (static_cast<uint32_t>(b.z) * 83492791u);
}

struct BlockIndexHash {
  size_t operator()(const BlockIndex& b) const { return HashBlock(b); }
};

/// One voxel: 12 bytes. weight == 0 means never observed.
struct Voxel {
  float sdf = 0.0f;
  float weight = 0.0f;
  uint8_t r = 0, g = 0, b = 0, pad = 0;
};
static_assert(sizeof(Voxel) == 12, "Voxel must stay 12 bytes (file format, GPU layout)");

/// Linear voxel index inside a block: x fastest.
TANDEM_HD inline int VoxelLinearIndex(int x, int y, int z) { return x + kBlockSize * (y + kBlockSize * z); }

/// What to do when a map holds max_blocks blocks and needs another.
enum class BudgetPolicy {
  kRefuse,         // new blocks are not allocated (their observations are dropped)
  kEvictFarthest,  // blocks farthest from the current camera are removed first
};

/// Parameters of a map. Defaults follow TANDEM (1 cm voxels in VO scale,
/// weights capped at 64); TANDEM's fusion code truncates at 4 voxels, its
/// paper quotes 0.1.
struct TsdfOptions {
  float voxel_size_m = 0.01f;
  float truncation_m = 0.04f;
  float max_weight = 64.0f;
  /// Depth outside [min_depth_m, max_depth_m] is not integrated.
  float min_depth_m = 0.05f;
  float max_depth_m = 10.0f;
  /// 0 = unlimited. Memory per block: kVoxelsPerBlock * 12 bytes = 6 KiB.
  int max_blocks = 0;
  BudgetPolicy budget_policy = BudgetPolicy::kEvictFarthest;
  /// CPU worker threads (0 = all cores).
  int num_threads = 0;

  float block_size_m() const { return voxel_size_m * kBlockSize; }
  /// Names the first bad field.
  Status Validate() const;
};

const char* BudgetPolicyName(BudgetPolicy p);

/// Block containing a world point.
BlockIndex BlockOf(const Eigen::Vector3f& p_world, float block_size_m);

}  // namespace tandem::tsdf
