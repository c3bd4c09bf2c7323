// A CUDA graph of one fixed-shape computation (internal; includes LibTorch).
//
// The caller owns static input tensors on the device, fills them on the
// current stream, then Run()s a body that reads them and returns its output
// tensors. The first Run warms the body up eagerly on a side stream (cuDNN's
// benchmark mode picks its algorithms, cuBLAS gets its workspace), captures
// it into a graph there and replays the graph on the current stream; later
// Runs only replay it: one launch instead of a few hundred operator
// dispatches. The outputs are static too: they are overwritten by the next
// Run, so the caller copies them (to the host or into its own tensors)
// before calling Release(). Acquire() makes the current stream wait until
// the previous use (on any stream) has released the buffers.
//
// Where this LibTorch has no CUDA graphs (TANDEM_TORCH_CUDA_GRAPHS unset: the
// CPU build) or on the CPU, Run() evaluates the body eagerly.
#pragma once

#include <functional>
#include <memory>
#include <vector>

#include <torch/torch.h>

namespace tandem::mvs::internal {

class CapturedGraph {
 public:
  using Body = std::function<std::vector<torch::Tensor>()>;

  CapturedGraph();
  ~CapturedGraph();
  CapturedGraph(const CapturedGraph&) = delete;
  CapturedGraph& operator=(const CapturedGraph&) = delete;

  /// Whether graphs are compiled in (a CUDA LibTorch with CUDAGraph).
  static bool Available();

  /// The current stream waits for the previous Release().
  void Acquire();
  /// Runs `body` (the same body every call) as described above. On the CPU,
  /// or without graph support, the body runs eagerly each time.
  std::vector<torch::Tensor> Run(const Body& body, torch::Device device);
  /// Marks the end of this use on the current stream.
  void Release();
  bool captured() const;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace tandem::mvs::internal
