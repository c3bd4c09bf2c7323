#include "tandem/service/map_backend.h"

#ifdef TANDEM_SERVICE_HAVE_CUDA_TSDF
#include "tandem/tsdf/tsdf_map_cuda.h"
#endif

namespace tandem::service {

const char* MapDeviceName(MapDevice device) {
  switch (device) {
    case MapDevice::kAuto: return "auto";
    case MapDevice::kCpu: return "cpu";
    case MapDevice::kCuda: return "cuda";
  }
  return "?";
}

StatusOr<MapDevice> ParseMapDevice(const std::string& name) {
  if (name == "auto") return MapDevice::kAuto;
  if (name == "cpu") return MapDevice::kCpu;
  if (name == "cuda") return MapDevice::kCuda;
  return InvalidArgument("map device \"" + name + "\": expected auto, cpu or cuda");
}

bool CudaMapAvailable() {
#ifdef TANDEM_SERVICE_HAVE_CUDA_TSDF
  return tsdf::CudaTsdfAvailable();
#else
  return false;
#endif
}

StatusOr<MapDevice> ResolveMapDevice(MapDevice device) {
  if (device == MapDevice::kCpu) return device;
  if (CudaMapAvailable()) return MapDevice::kCuda;
  if (device == MapDevice::kAuto) return MapDevice::kCpu;
#ifdef TANDEM_SERVICE_HAVE_CUDA_TSDF
  return FailedPrecondition("map device cuda: no usable CUDA device is present");
#else
  return FailedPrecondition("map device cuda: this server was built without the CUDA TSDF (server/tsdf, TANDEM_CUDA)");
#endif
}

namespace {

// What the two maps do differently behind the one interface: the CUDA map's
// mesh update can fail (a stream error), and it is saved through a CPU copy
// (the map file format is the CPU map's).
StatusOr<size_t> UpdateMeshOf(tsdf::TsdfMap& map) { return map.UpdateMesh(); }
Status SaveOf(const tsdf::TsdfMap& map, const std::string& path) { return map.Save(path); }
#ifdef TANDEM_SERVICE_HAVE_CUDA_TSDF
StatusOr<size_t> UpdateMeshOf(tsdf::CudaTsdfMap& map) { return map.TryUpdateMesh(); }
Status SaveOf(const tsdf::CudaTsdfMap& map, const std::string& path) {
  TANDEM_ASSIGN_OR_RETURN(std::unique_ptr<tsdf::TsdfMap> cpu, map.ToCpu());
  return cpu->Save(path);
}
#endif

// MapBackend over TsdfMap or CudaTsdfMap (the same calls on both).
template <typename Map>
class Backend final : public MapBackend {
 public:
  Backend(std::unique_ptr<Map> map, const char* device_name, int cuda_device)
      : map_(std::move(map)), device_name_(device_name), cuda_device_(cuda_device) {}
  const char* device_name() const override { return device_name_; }
  int cuda_device() const override { return cuda_device_; }
  const tsdf::TsdfOptions& options() const override { return map_->options(); }
  size_t num_blocks() const override { return map_->num_blocks(); }
  StatusOr<tsdf::IntegrateStats> Integrate(const DepthMap& depth, const ImageRgb* color, const PinholeCamera& camera,
                                           const SE3& T_world_cam) override {
    return map_->Integrate(depth, color, camera, T_world_cam);
  }
  StatusOr<tsdf::RaycastResult> Raycast(const PinholeCamera& camera, const SE3& T_world_cam,
                                        const tsdf::RaycastOptions& options) override {
    return map_->Raycast(camera, T_world_cam, options);
  }
  StatusOr<size_t> UpdateMesh() override { return UpdateMeshOf(*map_); }
  tsdf::MeshDelta MeshChangesSince(uint64_t since) const override { return map_->MeshChangesSince(since); }
  TriangleMesh ExtractMesh() const override { return map_->ExtractMesh(); }
  Status Save(const std::string& path) const override { return SaveOf(*map_, path); }

 private:
  std::unique_ptr<Map> map_;
  const char* device_name_;
  int cuda_device_;
};

#ifdef TANDEM_SERVICE_HAVE_CUDA_TSDF
StatusOr<tsdf::CudaTsdfConfig> CudaConfigFor(const tsdf::TsdfOptions& options, const MapGpuOptions& gpu) {
  tsdf::CudaTsdfConfig config;
  config.device = gpu.device;
  if (gpu.reserve_budget) {
    if (options.max_blocks <= 0) {
      return FailedPrecondition("map: a reserved GPU block budget needs max_blocks > 0 (set session.max_blocks)");
    }
    config.initial_block_capacity = options.max_blocks;
    config.max_block_capacity = options.max_blocks;
  }
  return config;
}
#endif

// TsdfMap::Load with the file's block budget replaced by `budget` (> 0).
StatusOr<std::unique_ptr<tsdf::TsdfMap>> LoadWithBudget(const std::string& path, int budget) {
  TANDEM_ASSIGN_OR_RETURN(std::unique_ptr<tsdf::TsdfMap> map, tsdf::TsdfMap::Load(path));
  if (Status set = map->SetMaxBlocks(budget); !set.ok()) {
    return Status(set.code(), "TSDF map '" + path + "': " + set.message());
  }
  return map;
}

}  // namespace

StatusOr<std::unique_ptr<MapBackend>> MapBackend::Create(const tsdf::TsdfOptions& options, MapDevice device,
                                                         const MapGpuOptions& gpu) {
  TANDEM_ASSIGN_OR_RETURN(MapDevice resolved, ResolveMapDevice(device));
#ifdef TANDEM_SERVICE_HAVE_CUDA_TSDF
  if (resolved == MapDevice::kCuda) {
    TANDEM_ASSIGN_OR_RETURN(tsdf::CudaTsdfConfig config, CudaConfigFor(options, gpu));
    TANDEM_ASSIGN_OR_RETURN(std::unique_ptr<tsdf::CudaTsdfMap> map, tsdf::CudaTsdfMap::Create(options, config));
    return std::unique_ptr<MapBackend>(new Backend<tsdf::CudaTsdfMap>(std::move(map), "cuda", gpu.device));
  }
#endif
  (void)resolved;
  (void)gpu;
  TANDEM_ASSIGN_OR_RETURN(std::unique_ptr<tsdf::TsdfMap> map, tsdf::TsdfMap::Create(options));
  return std::unique_ptr<MapBackend>(new Backend<tsdf::TsdfMap>(std::move(map), "cpu", -1));
}

StatusOr<std::unique_ptr<MapBackend>> MapBackend::Load(const std::string& path, MapDevice device,
                                                       const MapGpuOptions& gpu, int block_budget, int num_threads) {
  TANDEM_ASSIGN_OR_RETURN(MapDevice resolved, ResolveMapDevice(device));
  TANDEM_ASSIGN_OR_RETURN(std::unique_ptr<tsdf::TsdfMap> map,
                          block_budget > 0 ? LoadWithBudget(path, block_budget) : tsdf::TsdfMap::Load(path));
  TANDEM_RETURN_IF_ERROR(map->SetNumThreads(num_threads));
#ifdef TANDEM_SERVICE_HAVE_CUDA_TSDF
  if (resolved == MapDevice::kCuda) {
    TANDEM_ASSIGN_OR_RETURN(tsdf::CudaTsdfConfig config, CudaConfigFor(map->options(), gpu));
    TANDEM_ASSIGN_OR_RETURN(std::unique_ptr<tsdf::CudaTsdfMap> cuda, tsdf::CudaTsdfMap::FromCpu(*map, config));
    return std::unique_ptr<MapBackend>(new Backend<tsdf::CudaTsdfMap>(std::move(cuda), "cuda", gpu.device));
  }
#endif
  (void)resolved;
  (void)gpu;
  return std::unique_ptr<MapBackend>(new Backend<tsdf::TsdfMap>(std::move(map), "cpu", -1));
}

}  // namespace tandem::service
