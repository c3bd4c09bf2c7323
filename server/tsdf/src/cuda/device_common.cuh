// Device helpers shared by the kernels. Arithmetic mirrors the CPU map
// operation by operation (same order, same rounding: the target builds with
// -fmad=false and IEEE division/sqrt), so both maps make the same discrete
// decisions (blocks, pixels, zero crossings).
#pragma once

#include <cstdint>

#include "kernels.h"

namespace tandem::tsdf::cuda_internal {

struct Float3 {
  float x, y, z;
};

// std::min / std::max / std::clamp semantics (which argument wins on ties).
__device__ __forceinline__ float StdMin(float a, float b) { return b < a ? b : a; }
__device__ __forceinline__ float StdMax(float a, float b) { return a < b ? b : a; }
__device__ __forceinline__ float StdClamp(float v, float lo, float hi) { return v < lo ? lo : (hi < v ? hi : v); }

// Eigen's fixed-size 3x3 * 3x1 product sums as e0 + (e1 + e2) (its unrolled
// reduction splits halves); squaredNorm likewise.
__device__ __forceinline__ Float3 MatVec(const float* R, float x, float y, float z) {
  return {R[0] * x + (R[1] * y + R[2] * z), R[3] * x + (R[4] * y + R[5] * z), R[6] * x + (R[7] * y + R[8] * z)};
}
__device__ __forceinline__ float SquaredNorm(float x, float y, float z) { return x * x + (y * y + z * z); }

__device__ __forceinline__ bool ValidDepth(float d) { return isfinite(d) && d > 0.0f; }

__device__ __forceinline__ int FloorDiv(int a, int b) { return a >= 0 ? a / b : -((-a + b - 1) / b); }

/// std::lround for values whose magnitude fits an int (callers check).
__device__ __forceinline__ int RoundHalfAway(float v) { return static_cast<int>(roundf(v)); }

__device__ __forceinline__ uint64_t PackBlock(int x, int y, int z) {
  return (uint64_t(x + kPackOffset) << 42) | (uint64_t(y + kPackOffset) << 21) | uint64_t(z + kPackOffset);
}

/// Inverse of PackBlock.
__device__ __forceinline__ void UnpackBlock(uint64_t k, int* x, int* y, int* z) {
  constexpr uint64_t kMask = (uint64_t(1) << 21) - 1;
  *x = int(int64_t((k >> 42) & kMask) - kPackOffset);
  *y = int(int64_t((k >> 21) & kMask) - kPackOffset);
  *z = int(int64_t(k & kMask) - kPackOffset);
}

/// Hash of a packed key (the splitmix64 finaliser: low bits depend on all
/// key bits, which linear probing with a power-of-two mask needs).
__device__ __forceinline__ uint32_t MixKey(uint64_t k) {
  k ^= k >> 33;
  k *= 0xff51afd7ed558ccdull;
  k ^= k >> 33;
  k *= 0xc4ceb9fe1a85ec53ull;
  k ^= k >> 33;
  return static_cast<uint32_t>(k);
}

/// The slot stored for key, or -1.
__device__ __forceinline__ int32_t FindSlot(const HashTableView& t, uint64_t key) {
  uint32_t h = MixKey(key) & t.mask;
  for (uint32_t i = 0; i <= t.mask; ++i) {
    const uint64_t k = t.keys[h];
    if (k == key) return t.values[h];
    if (k == kEmptyKey) return -1;
    h = (h + 1) & t.mask;
  }
  return -1;
}

}  // namespace tandem::tsdf::cuda_internal
