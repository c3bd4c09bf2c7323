// Small CUDA helpers shared by the GPU libraries: error checking into
// Status, RAII streams and device buffers, and device discovery (the server
// places sessions on the least-loaded GPU). Host code may include this header
// without nvcc; only the .cu files need the CUDA compiler.
#pragma once

#include <cuda_runtime_api.h>

#include <string>
#include <utility>
#include <vector>

#include "tandem/common/status.h"

namespace tandem::cuda {

/// Ok, or an Internal status naming the CUDA error and `what` failed.
Status CheckCuda(cudaError_t err, const char* what);

#define TANDEM_CUDA_RETURN_IF_ERROR(expr) TANDEM_RETURN_IF_ERROR(::tandem::cuda::CheckCuda((expr), #expr))

struct DeviceInfo {
  int index = 0;
  std::string name;
  int compute_major = 0, compute_minor = 0;
  size_t total_bytes = 0;
  size_t free_bytes = 0;
  int multiprocessors = 0;
};

/// All visible devices; empty (not an error) on a machine without a GPU or
/// driver, so callers fall back to the CPU path.
std::vector<DeviceInfo> QueryDevices();

/// An owned CUDA stream (non-blocking w.r.t. the legacy default stream).
class Stream {
 public:
  static StatusOr<Stream> Create();
  Stream() = default;
  Stream(Stream&& o) noexcept : stream_(std::exchange(o.stream_, nullptr)) {}
  Stream& operator=(Stream&& o) noexcept {
    std::swap(stream_, o.stream_);
    return *this;
  }
  Stream(const Stream&) = delete;
  Stream& operator=(const Stream&) = delete;
  ~Stream();

  cudaStream_t get() const { return stream_; }
  Status Synchronize() const;

 private:
  cudaStream_t stream_ = nullptr;
};

/// An owned device allocation of `count` elements of T.
template <typename T>
class DeviceBuffer {
 public:
  DeviceBuffer() = default;
  static StatusOr<DeviceBuffer> Allocate(size_t count) {
    DeviceBuffer b;
    if (count == 0) return b;
    TANDEM_RETURN_IF_ERROR(CheckCuda(cudaMalloc(reinterpret_cast<void**>(&b.ptr_), count * sizeof(T)), "cudaMalloc"));
    b.count_ = count;
    return b;
  }
  DeviceBuffer(DeviceBuffer&& o) noexcept
      : ptr_(std::exchange(o.ptr_, nullptr)), count_(std::exchange(o.count_, 0)) {}
  DeviceBuffer& operator=(DeviceBuffer&& o) noexcept {
    std::swap(ptr_, o.ptr_);
    std::swap(count_, o.count_);
    return *this;
  }
  DeviceBuffer(const DeviceBuffer&) = delete;
  DeviceBuffer& operator=(const DeviceBuffer&) = delete;
  ~DeviceBuffer() {
    if (ptr_) cudaFree(ptr_);
  }

  T* get() const { return ptr_; }
  size_t size() const { return count_; }
  size_t bytes() const { return count_ * sizeof(T); }

  Status CopyFromHost(const T* host, size_t count, cudaStream_t stream) {
    if (count > count_) return InvalidArgument("DeviceBuffer::CopyFromHost: too many elements");
    return CheckCuda(cudaMemcpyAsync(ptr_, host, count * sizeof(T), cudaMemcpyHostToDevice, stream), "cudaMemcpyAsync");
  }
  Status CopyToHost(T* host, size_t count, cudaStream_t stream) const {
    if (count > count_) return InvalidArgument("DeviceBuffer::CopyToHost: too many elements");
    return CheckCuda(cudaMemcpyAsync(host, ptr_, count * sizeof(T), cudaMemcpyDeviceToHost, stream), "cudaMemcpyAsync");
  }

 private:
  T* ptr_ = nullptr;
  size_t count_ = 0;
};

/// Writes value to every element of a device array on `stream` (a kernel:
/// also a quick check that code for this GPU's architecture runs).
Status FillAsync(float* device_ptr, size_t count, float value, cudaStream_t stream);

}  // namespace tandem::cuda
