#include "tandem/service/map_backend.h"

#include <cstdio>
#include <cstring>
#include <fstream>

#include "tandem/common/io.h"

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

// TsdfMap's file header (server/tsdf/src/tsdf_map.cpp, versions 1 and 2
// alike): magic[8], uint32 version, float voxel_size, truncation,
// max_weight, min_depth, max_depth, int32 max_blocks, int32 budget_policy,
// uint64 block count; the file ends in a CRC-32 of everything before it.
constexpr char kMapMagic[8] = {'T', 'N', 'D', 'M', 'T', 'S', 'D', 'F'};
constexpr size_t kVersionOffset = 8, kOptionsOffset = 12, kMaxBlocksOffset = kOptionsOffset + 5 * 4,
                 kPolicyOffset = kMaxBlocksOffset + 4, kBlockCountOffset = kPolicyOffset + 4,
                 kHeaderBytes = kBlockCountOffset + 8;

Status ParseMapHeader(const char* h, size_t size, const std::string& path, MapFileHeader* out) {
  if (size < kHeaderBytes || std::memcmp(h, kMapMagic, 8) != 0) {
    return DataLoss("TSDF map '" + path + "' is not a TSDF map file (bad magic or shorter than its header)");
  }
  uint32_t version = 0;
  std::memcpy(&version, h + kVersionOffset, 4);
  if (version != 1 && version != 2) {
    return DataLoss("TSDF map '" + path + "' has format version " + std::to_string(version) + "; expected 1 or 2");
  }
  float f[5];
  std::memcpy(f, h + kOptionsOffset, sizeof f);
  int32_t max_blocks = 0, policy = 0;
  std::memcpy(&max_blocks, h + kMaxBlocksOffset, 4);
  std::memcpy(&policy, h + kPolicyOffset, 4);
  std::memcpy(&out->num_blocks, h + kBlockCountOffset, 8);
  tsdf::TsdfOptions& o = out->options;
  o.voxel_size_m = f[0];
  o.truncation_m = f[1];
  o.max_weight = f[2];
  o.min_depth_m = f[3];
  o.max_depth_m = f[4];
  o.max_blocks = max_blocks;
  o.budget_policy = policy == int32_t(tsdf::BudgetPolicy::kRefuse) ? tsdf::BudgetPolicy::kRefuse
                                                                    : tsdf::BudgetPolicy::kEvictFarthest;
  return Status::Ok();
}

// TsdfMap::Load with the file's block budget replaced by `budget` (> 0).
// The map library reads the budget from the file only, so the header's
// max_blocks is rewritten (and the checksum after it) in a copy next to the
// file, which is loaded and removed; the file itself is left as saved.
StatusOr<std::unique_ptr<tsdf::TsdfMap>> LoadWithBudget(const std::string& path, int budget) {
  TANDEM_ASSIGN_OR_RETURN(std::string bytes, ReadFile(path));
  MapFileHeader header;
  TANDEM_RETURN_IF_ERROR(ParseMapHeader(bytes.data(), bytes.size(), path, &header));
  if (header.options.max_blocks == budget) return tsdf::TsdfMap::Load(path);
  uint32_t crc = 0;
  if (bytes.size() >= kHeaderBytes + 4) std::memcpy(&crc, bytes.data() + bytes.size() - 4, 4);
  if (bytes.size() < kHeaderBytes + 4 || Crc32(bytes.data(), bytes.size() - 4) != crc) {
    return DataLoss("TSDF map '" + path + "' is corrupt (checksum mismatch)");
  }
  if (header.num_blocks > uint64_t(budget)) {
    return FailedPrecondition("TSDF map '" + path + "' holds " + std::to_string(header.num_blocks) +
                              " blocks, more than the block budget of " + std::to_string(budget) + " it is loaded with");
  }
  const int32_t b = budget;
  std::memcpy(&bytes[kMaxBlocksOffset], &b, 4);
  crc = Crc32(bytes.data(), bytes.size() - 4);
  std::memcpy(&bytes[bytes.size() - 4], &crc, 4);
  const std::string copy = path + ".budget";
  TANDEM_RETURN_IF_ERROR(WriteFile(copy, bytes));
  bytes.clear();
  bytes.shrink_to_fit();
  auto map = tsdf::TsdfMap::Load(copy);
  std::remove(copy.c_str());
  if (!map.ok()) return Status(map.status().code(), map.status().message() + " (a copy of '" + path + "')");
  return map;
}

}  // namespace

StatusOr<MapFileHeader> ReadMapFileHeader(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) return NotFound("cannot open TSDF map '" + path + "'");
  char h[kHeaderBytes];
  in.read(h, kHeaderBytes);
  MapFileHeader header;
  TANDEM_RETURN_IF_ERROR(ParseMapHeader(h, size_t(in.gcount()), path, &header));
  return header;
}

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
                                                       const MapGpuOptions& gpu, int block_budget) {
  TANDEM_ASSIGN_OR_RETURN(MapDevice resolved, ResolveMapDevice(device));
  TANDEM_ASSIGN_OR_RETURN(std::unique_ptr<tsdf::TsdfMap> map,
                          block_budget > 0 ? LoadWithBudget(path, block_budget) : tsdf::TsdfMap::Load(path));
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
