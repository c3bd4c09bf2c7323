#include "tandem/service/placement.h"

#include <algorithm>
#include <cstdio>
#include <limits>
#include <tuple>

#ifdef TANDEM_SERVICE_HAVE_CUDA_TSDF
#include "tandem/cuda/cuda_utils.h"
#endif
#ifdef TANDEM_SERVICE_HAVE_MVS
#include "tandem/mvs/mvs_device.h"
#endif

namespace tandem::service {

namespace {
std::string Mib(uint64_t bytes) {
  char buf[32];
  std::snprintf(buf, sizeof buf, "%.1f MiB", double(bytes) / double(1 << 20));
  return buf;
}
}  // namespace

std::string DeviceName(int device) { return device == kCpuDevice ? "cpu" : "cuda:" + std::to_string(device); }

int VisibleGpuCount() {
#if defined(TANDEM_SERVICE_HAVE_CUDA_TSDF)
  return int(cuda::QueryDevices().size());
#elif defined(TANDEM_SERVICE_HAVE_MVS)
  return mvs::CudaDeviceCount();
#else
  return 0;
#endif
}

StatusOr<int> ChooseDevice(const std::vector<GpuLoad>& gpus, uint64_t session_bytes, uint64_t limit_bytes) {
  if (gpus.empty()) return kCpuDevice;
  const GpuLoad* best = nullptr;
  for (const GpuLoad& g : gpus) {
    const bool fits = limit_bytes == 0 ||
                      (session_bytes <= limit_bytes && g.accounted_bytes <= limit_bytes - session_bytes);
    if (!fits) continue;
    if (best == nullptr || std::tie(g.sessions, g.accounted_bytes, g.device) <
                               std::tie(best->sessions, best->accounted_bytes, best->device)) {
      best = &g;
    }
  }
  if (best != nullptr) return best->device;
  std::string message = "no GPU has room for the session: it needs " +
                        (session_bytes == std::numeric_limits<uint64_t>::max()
                             ? std::string("an unbounded amount (no block budget: set session.max_blocks)")
                             : Mib(session_bytes)) +
                        " (its block budget, map scratch and MVS features), gpu_memory_limit_mib is " +
                        std::to_string(limit_bytes >> 20) + " MiB per GPU;";
  for (size_t i = 0; i < gpus.size(); ++i) {
    message += std::string(i ? "," : "") + " " + DeviceName(gpus[i].device) + " has " +
               Mib(gpus[i].accounted_bytes) + " accounted (" + std::to_string(gpus[i].sessions) + " sessions)";
  }
  return ResourceExhausted(message + "; close a session or ask for a smaller MapParameters.max_blocks");
}

uint64_t EstimateSessionGpuBytes(int max_blocks, int camera_width, int camera_height, bool map_on_gpu,
                                 int cached_keyframes, uint64_t mvs_feature_bytes) {
  uint64_t bytes = 0;
  if (map_on_gpu) {
    if (max_blocks <= 0) return std::numeric_limits<uint64_t>::max();
    bytes += uint64_t(max_blocks) * kGpuMapBytesPerBlock +
             uint64_t(std::max(camera_width, 0)) * uint64_t(std::max(camera_height, 0)) * kGpuMapBytesPerPixel +
             kGpuMapFixedBytes;
  }
  bytes += uint64_t(std::max(cached_keyframes, 0)) * mvs_feature_bytes;
  return bytes;
}

DevicePlacer::DevicePlacer(std::vector<Gpu> gpus, uint64_t limit_bytes)
    : state_(std::make_shared<State>()), limit_bytes_(limit_bytes) {
  for (const Gpu& g : gpus) state_->loads.push_back(GpuLoad{g.device, 0, g.base_bytes});
}

StatusOr<std::shared_ptr<const DevicePlacer::Placement>> DevicePlacer::Place(uint64_t session_bytes) {
  std::lock_guard<std::mutex> lock(state_->mutex);
  TANDEM_ASSIGN_OR_RETURN(int device, ChooseDevice(state_->loads, session_bytes, limit_bytes_));
  if (device == kCpuDevice) return std::make_shared<const Placement>();
  // Without a limit an unbounded session (no block budget) is accounted at 0.
  const uint64_t bytes = session_bytes == std::numeric_limits<uint64_t>::max() ? 0 : session_bytes;
  for (GpuLoad& g : state_->loads) {
    if (g.device != device) continue;
    ++g.sessions;
    g.accounted_bytes += bytes;
  }
  std::shared_ptr<State> state = state_;
  return std::shared_ptr<const Placement>(new Placement{device, bytes}, [state](const Placement* p) {
    {
      std::lock_guard<std::mutex> l(state->mutex);
      for (GpuLoad& g : state->loads) {
        if (g.device != p->device) continue;
        --g.sessions;
        g.accounted_bytes -= p->bytes;
      }
    }
    delete p;
  });
}

std::vector<GpuLoad> DevicePlacer::loads() const {
  std::lock_guard<std::mutex> lock(state_->mutex);
  return state_->loads;
}

}  // namespace tandem::service
