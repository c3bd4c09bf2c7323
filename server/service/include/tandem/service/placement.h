// Which device a session's GPU work runs on, and the server's GPU memory
// accounting (ServerOptions::gpus and gpu_memory_limit_mib).
//
// Placement. At OpenSession and LoadSession the server places the session on
// one of its GPUs (the `gpus` list, default every visible CUDA device): its
// TSDF map (map.device auto|cuda) and its CVA-MVSNet inference (the engine
// of that GPU, shared by every session placed there) run on that device.
// The load of a GPU is the pair (sessions placed on it, bytes accounted to
// it), compared in that order: the session goes to the GPU with the fewest
// sessions, among those the one with the fewest bytes, among those the
// lowest index. With no GPU in use (no CUDA device, or map and MVS both on
// the CPU) every session runs on the CPU ("cpu").
//
// Memory rule (an estimate the server keeps, not a measurement of the
// device): bytes accounted to a GPU = the footprint of its MVS engine,
// measured once after the engine's warm-up at start (MvsEngine::gpu_bytes),
// plus the estimate of every session placed there (EstimateSessionGpuBytes:
// the session's TSDF block budget x kGpuMapBytesPerBlock plus the map's
// scratch, and the MVS features the session caches). With
// gpu_memory_limit_mib > 0 a session is placed only where its estimate fits
// under the limit beside what is accounted already; where it fits nowhere,
// OpenSession / LoadSession get RESOURCE_EXHAUSTED with the numbers. Its
// CUDA map then allocates its whole block budget when it opens and never
// grows, so a map that fills its budget follows map.budget_policy (evict the
// farthest blocks, or refuse new ones) instead of taking more memory.
// The limit applies to GPUs only; CPU sessions are bounded by
// session.max_blocks alone.
#pragma once

#include <cstdint>
#include <memory>
#include <mutex>
#include <string>
#include <vector>

#include "tandem/common/status.h"

namespace tandem::service {

/// The device index of "the CPU" in placement results.
inline constexpr int kCpuDevice = -1;
/// "cpu" for kCpuDevice, else "cuda:K".
std::string DeviceName(int device);

/// CUDA devices this build of the server can use now: the CUDA runtime's
/// count where the CUDA TSDF is built, else LibTorch's (CUDA LibTorch);
/// 0 without either or without a GPU.
int VisibleGpuCount();

/// What the server has placed on one GPU.
struct GpuLoad {
  int device = 0;               ///< CUDA device index
  int sessions = 0;             ///< sessions placed there now
  uint64_t accounted_bytes = 0; ///< MVS engine footprint + the sessions' estimates
};

/// The placement policy (see the top of this file): the least loaded GPU of
/// `gpus` on which `session_bytes` fits under `limit_bytes` (0 = no limit);
/// kCpuDevice when `gpus` is empty. ResourceExhausted, naming the limit,
/// the session's estimate and every GPU's accounted bytes, when it fits
/// nowhere.
StatusOr<int> ChooseDevice(const std::vector<GpuLoad>& gpus, uint64_t session_bytes, uint64_t limit_bytes);

/// Voxels (512 x 12 bytes) plus the CUDA map's per-block tables (hash
/// table at most a quarter full while it is rebuilt, slot keys, dirty flags),
/// rounded up.
inline constexpr uint64_t kGpuMapBytesPerBlock = 6144 + 128;
/// Scratch of one CUDA map besides its blocks: per camera pixel (depth,
/// colour, ray-cast depth, colour and normals), and a fixed allowance for the
/// touched-block set, the initial hash table and the meshing buffers.
inline constexpr uint64_t kGpuMapBytesPerPixel = 32;
inline constexpr uint64_t kGpuMapFixedBytes = uint64_t(32) << 20;

/// The GPU bytes the server accounts to one session: when its map is on the
/// GPU, max_blocks x kGpuMapBytesPerBlock + width x height x
/// kGpuMapBytesPerPixel + kGpuMapFixedBytes; when its MVS is on the GPU,
/// plus cached_keyframes x mvs_feature_bytes (the features of the keyframes
/// in its window; MvsEngine::feature_bytes). max_blocks 0 (no budget) with
/// the map on the GPU has no bound: UINT64_MAX.
uint64_t EstimateSessionGpuBytes(int max_blocks, int camera_width, int camera_height, bool map_on_gpu,
                                 int cached_keyframes, uint64_t mvs_feature_bytes);

/// The server's book of placements (thread-safe). Each GPU starts with its
/// base bytes (the MVS engine's footprint); Place adds a session, and the
/// returned placement gives its share back when the last copy is dropped.
/// The session holds the only copy and drops it when it is closed or
/// expires (Session::Retire, right after freeing its map), not when the
/// session object goes: streams and jobs may hold that a while longer.
class DevicePlacer {
 public:
  struct Gpu {
    int device = 0;
    uint64_t base_bytes = 0;
  };
  /// A session's place; `device` kCpuDevice when the placer has no GPUs.
  struct Placement {
    int device = kCpuDevice;
    uint64_t bytes = 0;  ///< accounted to `device` while this lives
  };

  /// `limit_bytes` 0 = no limit. No GPUs: every placement is the CPU.
  DevicePlacer(std::vector<Gpu> gpus, uint64_t limit_bytes);
  /// Places a session of `session_bytes` (ChooseDevice over the current loads).
  StatusOr<std::shared_ptr<const Placement>> Place(uint64_t session_bytes);
  std::vector<GpuLoad> loads() const;
  uint64_t limit_bytes() const { return limit_bytes_; }
  bool has_gpus() const { return !state_->loads.empty(); }

 private:
  struct State {
    std::mutex mutex;
    std::vector<GpuLoad> loads;
  };
  std::shared_ptr<State> state_;  // shared with the placements (they may outlive the placer)
  uint64_t limit_bytes_ = 0;
};

}  // namespace tandem::service
