#include "tandem/cuda/cuda_utils.h"

namespace tandem::cuda {

Status CheckCuda(cudaError_t err, const char* what) {
  if (err == cudaSuccess) return Status::Ok();
  return Internal(std::string(what) + " failed: " + cudaGetErrorName(err) + " (" + cudaGetErrorString(err) + ")");
}

std::vector<DeviceInfo> QueryDevices() {
  std::vector<DeviceInfo> out;
  int n = 0;
  if (cudaGetDeviceCount(&n) != cudaSuccess) {
    cudaGetLastError();  // clear the sticky "no driver" error
    return out;
  }
  int current = 0;
  cudaGetDevice(&current);
  for (int i = 0; i < n; ++i) {
    cudaDeviceProp p;
    if (cudaGetDeviceProperties(&p, i) != cudaSuccess) continue;
    DeviceInfo d;
    d.index = i;
    d.name = p.name;
    d.compute_major = p.major;
    d.compute_minor = p.minor;
    d.total_bytes = p.totalGlobalMem;
    d.multiprocessors = p.multiProcessorCount;
    if (cudaSetDevice(i) == cudaSuccess) {
      size_t free_b = 0, total_b = 0;
      if (cudaMemGetInfo(&free_b, &total_b) == cudaSuccess) d.free_bytes = free_b;
    }
    out.push_back(d);
  }
  cudaSetDevice(current);
  return out;
}

StatusOr<Stream> Stream::Create() {
  Stream s;
  TANDEM_RETURN_IF_ERROR(CheckCuda(cudaStreamCreateWithFlags(&s.stream_, cudaStreamNonBlocking), "cudaStreamCreate"));
  return s;
}

Stream::~Stream() {
  if (stream_) cudaStreamDestroy(stream_);
}

Status Stream::Synchronize() const { return CheckCuda(cudaStreamSynchronize(stream_), "cudaStreamSynchronize"); }

}  // namespace tandem::cuda
