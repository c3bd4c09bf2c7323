// The session's TSDF map on the CPU (tsdf::TsdfMap) or on a CUDA device
// (tsdf::CudaTsdfMap), behind one interface. Both follow the same
// behaviour (server/tsdf); the service drives them alike. Saving always
// writes the CPU map file format (a CUDA map is downloaded first), so a
// session saved on a GPU server loads on a CPU one and the other way round.
#pragma once

#include <cstdint>
#include <memory>
#include <string>

#include "tandem/common/status.h"
#include "tandem/tsdf/tsdf_map.h"

namespace tandem::service {

/// Where a session's map lives.
enum class MapDevice {
  kAuto,  ///< CUDA when this build has the CUDA map and a GPU is present, else the CPU
  kCpu,
  kCuda,  ///< an error when unavailable
};
const char* MapDeviceName(MapDevice device);  ///< "auto", "cpu", "cuda"
/// "auto" | "cpu" | "cuda"; InvalidArgument naming the value otherwise.
StatusOr<MapDevice> ParseMapDevice(const std::string& name);
/// Whether this build has the CUDA map and a CUDA device is present now.
bool CudaMapAvailable();
/// kAuto resolved (kCpu or kCuda); FailedPrecondition for kCuda when unavailable.
StatusOr<MapDevice> ResolveMapDevice(MapDevice device);

/// Where a CUDA map lives and how it allocates (the server's placement,
/// placement.h). Ignored for CPU maps.
struct MapGpuOptions {
  int device = 0;  ///< CUDA device index
  /// Allocate the whole block budget (TsdfOptions::max_blocks, > 0) when
  /// the map is made and never more (CudaTsdfConfig initial and max block
  /// capacity): the server's GPU memory limit counts on it. Otherwise the
  /// block pool starts small and doubles as needed.
  bool reserve_budget = false;
};


class MapBackend {
 public:
  virtual ~MapBackend() = default;
  /// "cpu" or "cuda".
  virtual const char* device_name() const = 0;
  /// The CUDA device of a CUDA map; kCpuDevice (-1) for the CPU map.
  virtual int cuda_device() const = 0;
  virtual const tsdf::TsdfOptions& options() const = 0;
  virtual size_t num_blocks() const = 0;
  virtual StatusOr<tsdf::IntegrateStats> Integrate(const DepthMap& depth, const ImageRgb* color,
                                                   const PinholeCamera& camera, const SE3& T_world_cam) = 0;
  virtual StatusOr<tsdf::RaycastResult> Raycast(const PinholeCamera& camera, const SE3& T_world_cam,
                                                const tsdf::RaycastOptions& options) = 0;
  /// Re-meshes changed blocks; returns how many (an error only on the GPU).
  virtual StatusOr<size_t> UpdateMesh() = 0;
  virtual tsdf::MeshDelta MeshChangesSince(uint64_t since) const = 0;
  virtual TriangleMesh ExtractMesh() const = 0;
  /// TsdfMap's file format (see tsdf_map.h).
  virtual Status Save(const std::string& path) const = 0;

  /// A new map on `device` (kAuto resolved as ResolveMapDevice does); a
  /// CUDA map as `gpu` says.
  static StatusOr<std::unique_ptr<MapBackend>> Create(const tsdf::TsdfOptions& options, MapDevice device,
                                                      const MapGpuOptions& gpu = {});
  /// A map file (TsdfMap::Save), placed on `device` (and `gpu`).
  /// `block_budget` > 0 replaces the file's TsdfOptions::max_blocks (the
  /// server's current session.max_blocks for a loaded session);
  /// FailedPrecondition, naming both numbers, when the file holds more
  /// blocks than that. 0 keeps the file's budget. `num_threads` is the CPU
  /// map's worker threads (0: all cores); files do not keep it. The rest of
  /// the options, the budget policy among them, are the file's.
  static StatusOr<std::unique_ptr<MapBackend>> Load(const std::string& path, MapDevice device,
                                                    const MapGpuOptions& gpu = {}, int block_budget = 0,
                                                    int num_threads = 0);
};

}  // namespace tandem::service
