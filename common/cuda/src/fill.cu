#include "tandem/cuda/cuda_utils.h"

namespace tandem::cuda {
namespace {

__global__ void FillKernel(float* p, size_t n, float v) {
  const size_t i = blockIdx.x * size_t(blockDim.x) + threadIdx.x;
  if (i < n) p[i] = v;
}

}  // namespace

Status FillAsync(float* device_ptr, size_t count, float value, cudaStream_t stream) {
  if (count == 0) return Status::Ok();
  const int threads = 256;
  const unsigned blocks = static_cast<unsigned>((count + threads - 1) / threads);
  FillKernel<<<blocks, threads, 0, stream>>>(device_ptr, count, value);
  return CheckCuda(cudaGetLastError(), "FillKernel launch");
}

}  // namespace tandem::cuda
