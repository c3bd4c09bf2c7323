#include "tandem/mvs/mvs_device.h"

#include <mutex>
#include <set>

#include <torch/torch.h>
#include <torch/version.h>
#ifdef TANDEM_TORCH_CUDA
#include <c10/cuda/CUDACachingAllocator.h>
#include <c10/cuda/CUDAStream.h>
#endif

#include "tandem/mvs/internal/network.h"

namespace tandem::mvs {
namespace {

StatusOr<torch::Device> CudaDevice(const std::string& device) {
  TANDEM_ASSIGN_OR_RETURN(torch::Device d, internal::ParseDevice(device));
  if (!d.is_cuda()) return FailedPrecondition("device '" + device + "' is not a CUDA device");
#ifndef TANDEM_TORCH_CUDA
  (void)d;
  return FailedPrecondition("this build links a LibTorch without CUDA (" + TorchVersion() + ")");
#else
  return d;
#endif
}

#ifdef TANDEM_TORCH_MEMORY_STATS
// The caching allocator is set up at the process's first CUDA allocation;
// before that its statistics calls throw ("Invalid device argument ...: did
// you call init?"), which is where the server asks for them first. One
// small allocation sets it up.
// Once per device (an allocation per call would move the peak counters).
void InitCudaAllocator(const torch::Device& d) {
  static std::mutex mutex;
  static std::set<int> ready;
  std::lock_guard<std::mutex> lock(mutex);
  if (ready.count(int(d.index()))) return;
  (void)torch::empty({1}, torch::TensorOptions().device(d));
  ready.insert(int(d.index()));
}
#endif

}  // namespace

std::string TorchVersion() { return TORCH_VERSION; }

bool BuiltWithCuda() {
#ifdef TANDEM_TORCH_CUDA
  return true;
#else
  return false;
#endif
}

bool CudnnTf32Allowed() { return at::globalContext().allowTF32CuDNN(); }

void SetCudnnTf32Allowed(bool allowed) { at::globalContext().setAllowTF32CuDNN(allowed); }

int CudaDeviceCount() { return torch::cuda::is_available() ? int(torch::cuda::device_count()) : 0; }

StatusOr<std::string> DeviceDescription(const std::string& device) {
  TANDEM_ASSIGN_OR_RETURN(torch::Device d, internal::ParseDevice(device));
  if (d.is_cpu()) return std::string("cpu");
  TANDEM_ASSIGN_OR_RETURN(d, CudaDevice(device));
  // The name needs the CUDA runtime's API, which this library does not link
  // directly; nvidia-smi tells it.
  return "CUDA device " + std::to_string(int(d.index())) + " of " + std::to_string(CudaDeviceCount());
}

StatusOr<CudaStream> PoolStream(const std::string& device) {
  TANDEM_ASSIGN_OR_RETURN(torch::Device d, internal::ParseDevice(device));
  if (d.is_cpu()) return CudaStream(nullptr);
  TANDEM_ASSIGN_OR_RETURN(d, CudaDevice(device));
#ifdef TANDEM_TORCH_CUDA
  return CudaStream(c10::cuda::getStreamFromPool(false, d.index()).stream());
#else
  return CudaStream(nullptr);
#endif
}

Status SynchronizeStream(const std::string& device, CudaStream stream) {
  TANDEM_ASSIGN_OR_RETURN(torch::Device d, internal::ParseDevice(device));
  if (d.is_cpu()) return Status::Ok();
  TANDEM_ASSIGN_OR_RETURN(d, CudaDevice(device));
#ifdef TANDEM_TORCH_CUDA
  try {
    if (stream == nullptr) {
      c10::cuda::getCurrentCUDAStream(d.index()).synchronize();
    } else {
      c10::cuda::getStreamFromExternal(stream, d.index()).synchronize();
    }
  } catch (const std::exception& e) {
    return Internal(std::string("CUDA stream synchronisation failed: ") + e.what());
  }
#else
  (void)stream;
#endif
  return Status::Ok();
}

Status ResetPeakMemory(const std::string& device) {
  TANDEM_ASSIGN_OR_RETURN(torch::Device d, CudaDevice(device));
#ifdef TANDEM_TORCH_MEMORY_STATS
  try {
    InitCudaAllocator(d);
    c10::cuda::CUDACachingAllocator::resetPeakStats(d.index());
  } catch (const std::exception& e) {
    return Internal(std::string("CUDA allocator statistics: ") + e.what());
  }
  return Status::Ok();
#else
  (void)d;
  return FailedPrecondition("this LibTorch's CUDA caching allocator statistics are not available to the build");
#endif
}

StatusOr<DeviceMemoryStats> MemoryStats(const std::string& device) {
  TANDEM_ASSIGN_OR_RETURN(torch::Device d, CudaDevice(device));
#ifdef TANDEM_TORCH_MEMORY_STATS
  try {
    InitCudaAllocator(d);
    const auto stats = c10::cuda::CUDACachingAllocator::getDeviceStats(d.index());
    DeviceMemoryStats m;
    // Index 0 is StatType::AGGREGATE (all pools) in every LibTorch version.
    m.allocated_bytes = stats.allocated_bytes[0].current;
    m.peak_allocated_bytes = stats.allocated_bytes[0].peak;
    m.peak_reserved_bytes = stats.reserved_bytes[0].peak;
    return m;
  } catch (const std::exception& e) {
    return Internal(std::string("CUDA allocator statistics: ") + e.what());
  }
#else
  (void)d;
  return FailedPrecondition("this LibTorch's CUDA caching allocator statistics are not available to the build");
#endif
}

}  // namespace tandem::mvs
