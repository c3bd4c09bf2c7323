// Makes a caller's CUDA stream current for the duration of one call
// (internal; includes LibTorch). TANDEM_TORCH_CUDA is defined where the build
// links a CUDA LibTorch (server/mvs/CMakeLists.txt); without it the scope
// does nothing.
#pragma once

#include <optional>

#include <torch/torch.h>
#ifdef TANDEM_TORCH_CUDA
#include <c10/cuda/CUDAGuard.h>
#include <c10/cuda/CUDAStream.h>
#endif

#include "tandem/mvs/cva_mvsnet.h"

namespace tandem::mvs::internal {

class StreamScope {
 public:
  /// On a CUDA device: `stream` (or the device's current stream, if null)
  /// becomes current and `device` the current device. On the CPU: nothing.
  StreamScope(torch::Device device, CudaStream stream) {
#ifdef TANDEM_TORCH_CUDA
    if (!device.is_cuda()) return;
    if (stream != nullptr) {
      stream_guard_.emplace(c10::cuda::getStreamFromExternal(stream, device.index()));
    } else {
      device_guard_.emplace(device);
    }
#else
    (void)device;
    (void)stream;
#endif
  }

 private:
#ifdef TANDEM_TORCH_CUDA
  std::optional<c10::cuda::CUDAStreamGuard> stream_guard_;
  std::optional<c10::cuda::CUDAGuard> device_guard_;
#endif
};

}  // namespace tandem::mvs::internal
