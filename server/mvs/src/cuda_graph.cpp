#include "tandem/mvs/internal/cuda_graph.h"

#include <string>

#ifdef TANDEM_TORCH_CUDA_GRAPHS
#include <ATen/cuda/CUDAEvent.h>
#include <ATen/cuda/CUDAGraph.h>
#include <c10/cuda/CUDAGuard.h>
#include <c10/cuda/CUDAStream.h>
#endif

namespace tandem::mvs::internal {

struct CapturedGraph::Impl {
#ifdef TANDEM_TORCH_CUDA_GRAPHS
  std::unique_ptr<at::cuda::CUDAGraph> graph;
  std::vector<torch::Tensor> outputs;
  at::cuda::CUDAEvent released;  // recorded by Release(); waited for by Acquire()
  c10::DeviceIndex device_index = -1;
#endif
};

CapturedGraph::CapturedGraph() : impl_(std::make_unique<Impl>()) {}
CapturedGraph::~CapturedGraph() = default;

bool CapturedGraph::Available() {
#ifdef TANDEM_TORCH_CUDA_GRAPHS
  return true;
#else
  return false;
#endif
}

bool CapturedGraph::captured() const {
#ifdef TANDEM_TORCH_CUDA_GRAPHS
  return impl_->graph != nullptr;
#else
  return false;
#endif
}

void CapturedGraph::Acquire() {
#ifdef TANDEM_TORCH_CUDA_GRAPHS
  // No-op before the first Release() (the event does not exist yet).
  if (impl_->device_index >= 0) impl_->released.block(c10::cuda::getCurrentCUDAStream(impl_->device_index));
#endif
}

void CapturedGraph::Release() {
#ifdef TANDEM_TORCH_CUDA_GRAPHS
  if (impl_->device_index >= 0) impl_->released.record(c10::cuda::getCurrentCUDAStream(impl_->device_index));
#endif
}

std::vector<torch::Tensor> CapturedGraph::Run(const Body& body, torch::Device device) {
#ifdef TANDEM_TORCH_CUDA_GRAPHS
  if (device.is_cuda()) {
    const c10::DeviceIndex index = device.index();
    impl_->device_index = index;
    if (!impl_->graph) {
      const c10::cuda::CUDAStream current = c10::cuda::getCurrentCUDAStream(index);
      // Capture needs a stream other than the legacy default one; warm-up
      // and capture share it so that cuBLAS' per-stream workspace is the one
      // the graph uses.
      const c10::cuda::CUDAStream side = c10::cuda::getStreamFromPool(false, index);
      at::cuda::CUDAEvent inputs_ready;
      inputs_ready.record(current);
      inputs_ready.block(side);
      {
        c10::cuda::CUDAStreamGuard guard(side);
        (void)body();  // warm-up: cuDNN benchmarks its algorithms for these shapes now
        auto graph = std::make_unique<at::cuda::CUDAGraph>();
        graph->capture_begin();
        std::vector<torch::Tensor> outputs;
        try {
          outputs = body();
        } catch (...) {
          // End the capture so the stream leaves capture mode, then report.
          try {
            graph->capture_end();
          } catch (...) {
          }
          throw;
        }
        graph->capture_end();
        impl_->outputs = std::move(outputs);
        impl_->graph = std::move(graph);
      }
      at::cuda::CUDAEvent warmed_up;
      warmed_up.record(side);
      warmed_up.block(current);
    }
    impl_->graph->replay();
    return impl_->outputs;
  }
#else
  (void)device;
#endif
  return body();
}

}  // namespace tandem::mvs::internal
