// The block hash table's bulk operations. Keys are claimed with atomicCAS on
// the 64-bit key word; the value is written by the claiming thread and only
// read by later kernels (stream order), so no reader sees a half entry.
#include "device_common.cuh"

namespace tandem::tsdf::cuda_internal {
namespace {

constexpr int kThreads = 256;

unsigned GridFor(size_t n) { return static_cast<unsigned>((n + kThreads - 1) / kThreads); }

__global__ void InsertKernel(HashTableView t, const uint64_t* keys, const int32_t* values, int n, int* failures) {
  const int i = blockIdx.x * blockDim.x + threadIdx.x;
  if (i >= n) return;
  const uint64_t key = keys[i];
  uint32_t h = MixKey(key) & t.mask;
  for (uint32_t probe = 0; probe <= t.mask; ++probe) {
    // Tombstones are not reused: the host rebuilds the table before they
    // and live keys together pass half the capacity.
    if (t.keys[h] == kEmptyKey) {
      const unsigned long long prev = atomicCAS(reinterpret_cast<unsigned long long*>(t.keys + h),
                                                static_cast<unsigned long long>(kEmptyKey),
                                                static_cast<unsigned long long>(key));
      if (prev == kEmptyKey) {
        t.values[h] = values[i];
        return;
      }
    }
    h = (h + 1) & t.mask;
  }
  atomicAdd(failures, 1);
}

__global__ void EraseKernel(HashTableView t, const uint64_t* keys, int n) {
  const int i = blockIdx.x * blockDim.x + threadIdx.x;
  if (i >= n) return;
  const uint64_t key = keys[i];
  uint32_t h = MixKey(key) & t.mask;
  for (uint32_t probe = 0; probe <= t.mask; ++probe) {
    const uint64_t k = t.keys[h];
    if (k == key) {
      t.keys[h] = kTombstoneKey;
      return;
    }
    if (k == kEmptyKey) return;
    h = (h + 1) & t.mask;
  }
}

__global__ void FindKernel(HashTableView t, const uint64_t* keys, int n, int32_t* out) {
  const int i = blockIdx.x * blockDim.x + threadIdx.x;
  if (i < n) out[i] = FindSlot(t, keys[i]);
}

}  // namespace

cudaError_t ClearHashKeys(uint64_t* keys, size_t capacity, cudaStream_t stream) {
  // 0xFF bytes make kEmptyKey.
  return cudaMemsetAsync(keys, 0xFF, capacity * sizeof(uint64_t), stream);
}

cudaError_t HashInsert(HashTableView table, const uint64_t* keys, const int32_t* values, int n, int* failures,
                       cudaStream_t stream) {
  if (n <= 0) return cudaSuccess;
  InsertKernel<<<GridFor(size_t(n)), kThreads, 0, stream>>>(table, keys, values, n, failures);
  return cudaGetLastError();
}

cudaError_t HashErase(HashTableView table, const uint64_t* keys, int n, cudaStream_t stream) {
  if (n <= 0) return cudaSuccess;
  EraseKernel<<<GridFor(size_t(n)), kThreads, 0, stream>>>(table, keys, n);
  return cudaGetLastError();
}

cudaError_t HashFind(HashTableView table, const uint64_t* keys, int n, int32_t* values_out, cudaStream_t stream) {
  if (n <= 0) return cudaSuccess;
  FindKernel<<<GridFor(size_t(n)), kThreads, 0, stream>>>(table, keys, n, values_out);
  return cudaGetLastError();
}

bool KernelsRunnable() {
  cudaFuncAttributes attr;
  const cudaError_t err = cudaFuncGetAttributes(&attr, FindKernel);
  if (err != cudaSuccess) {
    cudaGetLastError();  // clear it: "no kernel image" must not poison later calls
    return false;
  }
  return true;
}

}  // namespace tandem::tsdf::cuda_internal
