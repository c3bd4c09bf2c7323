// Device helpers of the mvs library for callers that do not include
// LibTorch: which devices this build can use, LibTorch-pool CUDA streams,
// stream synchronisation and the CUDA caching allocator's memory counters
// (what benchmarks report). Every function works in a CPU-only LibTorch
// build: CUDA requests then fail with FailedPrecondition.
#pragma once

#include <cstdint>
#include <string>

#include "tandem/common/status.h"
#include "tandem/mvs/cva_mvsnet.h"

namespace tandem::mvs {

/// LibTorch's version, e.g. "1.13.0" or "2.11.0".
std::string TorchVersion();
/// Whether this build links a CUDA LibTorch (compile-time).
bool BuiltWithCuda();
/// Number of CUDA devices visible now (0 without a CUDA LibTorch or GPU).
int CudaDeviceCount();
/// "cpu", or "CUDA device N of M" for "cuda[:N]".
StatusOr<std::string> DeviceDescription(const std::string& device);

/// Whether cuDNN convolutions may use TF32 on Ampere and newer GPUs
/// (LibTorch's default: yes). TF32 keeps 10 mantissa bits, so FP32 results
/// then depend on the convolution algorithm cuDNN picks; turn it off to
/// compare two FP32 networks exactly. Process-wide; no-op on the CPU.
bool CudnnTf32Allowed();
void SetCudnnTf32Allowed(bool allowed);

/// A stream from LibTorch's CUDA stream pool on `device` ("cuda[:N]"); the
/// pool owns it and it lives as long as the process. Null on the CPU.
StatusOr<CudaStream> PoolStream(const std::string& device);
/// Waits for the work queued on `stream` (null: the device's current stream).
/// No-op on the CPU.
Status SynchronizeStream(const std::string& device, CudaStream stream);

/// Counters of LibTorch's CUDA caching allocator for one device, bytes.
struct DeviceMemoryStats {
  int64_t allocated_bytes = 0;       ///< held by tensors now
  int64_t peak_allocated_bytes = 0;  ///< most held by tensors since the last reset
  int64_t peak_reserved_bytes = 0;   ///< most taken from the driver (cached included)
};
/// Starts a new peak-measurement interval on `device`.
Status ResetPeakMemory(const std::string& device);
/// The counters; FailedPrecondition on the CPU or where the allocator does
/// not report them.
StatusOr<DeviceMemoryStats> MemoryStats(const std::string& device);

}  // namespace tandem::mvs
