// Host side of the CUDA map: validation, the block list mirror, the memory
// budget, slot and hash-table management, mesh versions. The policy code
// follows TsdfMap (tsdf_map.cpp) line by line; the per-voxel and per-pixel
// work runs in the kernels (kernels.h).
#include "tandem/tsdf/tsdf_map_cuda.h"

#include <algorithm>
#include <array>
#include <cmath>
#include <cstddef>
#include <cstring>
#include <mutex>
#include <string>
#include <type_traits>

#include "kernels.h"
#include "tandem/tsdf/internal/mesh_store.h"
#include "tandem/tsdf/marching_cubes.h"

namespace tandem::tsdf {
namespace {

namespace ci = cuda_internal;
using cuda::CheckCuda;
using cuda::DeviceBuffer;
using Vec3f = Eigen::Vector3f;

static_assert(ci::kBlockSide == kBlockSize, "kernel block size differs from types.h");
static_assert(sizeof(ci::GpuVoxel) == sizeof(Voxel) && offsetof(ci::GpuVoxel, sdf) == offsetof(Voxel, sdf) &&
                  offsetof(ci::GpuVoxel, weight) == offsetof(Voxel, weight) &&
                  offsetof(ci::GpuVoxel, r) == offsetof(Voxel, r) && offsetof(ci::GpuVoxel, b) == offsetof(Voxel, b),
              "GpuVoxel must have Voxel's layout");
static_assert(sizeof(Rgb8) == 3, "colour images are copied as RGB bytes");
static_assert(sizeof(Eigen::Vector3f) == 3 * sizeof(float), "normal images are copied as float triples");
// CudaTsdfMap::slot_meshes_ keeps pointers to store entries across inserts.
static_assert(std::is_same_v<internal::MeshStore,
                             std::unordered_map<BlockIndex, internal::StoredMesh, BlockIndexHash>>,
              "slot -> store entry pointers need a map whose references survive inserts (unordered_map)");

constexpr uint64_t kPackOffset = uint64_t(1) << 20;

// The CPU map's key packing (21 bits per axis); key order = BlockIndex order.
uint64_t PackBlock(const BlockIndex& b) {
  return (uint64_t(int64_t(b.x) + int64_t(kPackOffset)) << 42) | (uint64_t(int64_t(b.y) + int64_t(kPackOffset)) << 21) |
         uint64_t(int64_t(b.z) + int64_t(kPackOffset));
}
BlockIndex UnpackBlock(uint64_t k) {
  constexpr uint64_t kMask = (uint64_t(1) << 21) - 1;
  return {int32_t(int64_t((k >> 42) & kMask) - int64_t(kPackOffset)),
          int32_t(int64_t((k >> 21) & kMask) - int64_t(kPackOffset)), int32_t(int64_t(k & kMask) - int64_t(kPackOffset))};
}

bool FinitePose(const SE3& T) { return T.translation().allFinite() && T.quaternion().coeffs().allFinite(); }
bool IsPowerOfTwo(int v) { return v > 0 && (v & (v - 1)) == 0; }

ci::RigidF ToRigid(const Eigen::Matrix3f& R, const Vec3f& t) {
  ci::RigidF out{};
  for (int i = 0; i < 3; ++i) {
    for (int j = 0; j < 3; ++j) out.R[3 * i + j] = R(i, j);
    out.t[i] = t[i];
  }
  return out;
}

ci::PinholeF ToPinhole(const PinholeCamera& c) {
  return {float(c.fx), float(c.fy), float(c.cx), float(c.cy), c.width, c.height};
}

// Makes the config's device current for a scope, and restores the caller's.
class DeviceScope {
 public:
  explicit DeviceScope(int device) {
    if (cudaGetDevice(&previous_) != cudaSuccess) previous_ = -1;
    status_ = CheckCuda(cudaSetDevice(device), "cudaSetDevice");
    changed_ = status_.ok() && previous_ != device;
  }
  ~DeviceScope() {
    if (changed_ && previous_ >= 0) cudaSetDevice(previous_);
  }
  const Status& status() const { return status_; }

 private:
  int previous_ = -1;
  bool changed_ = false;
  Status status_;
};

#define TANDEM_DEVICE_SCOPE(device)  \
  DeviceScope device_scope(device);  \
  TANDEM_RETURN_IF_ERROR(device_scope.status())

Status Sync(cudaStream_t stream) { return CheckCuda(cudaStreamSynchronize(stream), "cudaStreamSynchronize"); }

// Makes buf hold at least n elements; the old contents are dropped. The
// stream is drained first: a pending kernel may still use the old memory.
template <typename T>
Status Reserve(DeviceBuffer<T>* buf, size_t n, cudaStream_t stream) {
  if (buf->size() >= n) return Status::Ok();
  const size_t count = std::max(n, buf->size() * 3 / 2);
  TANDEM_RETURN_IF_ERROR(Sync(stream));
  *buf = DeviceBuffer<T>();  // free first: scratch contents need not survive
  TANDEM_ASSIGN_OR_RETURN(*buf, DeviceBuffer<T>::Allocate(count));
  return Status::Ok();
}

template <typename T>
Status Upload(DeviceBuffer<T>* buf, const std::vector<T>& host, cudaStream_t stream) {
  if (host.empty()) return Status::Ok();
  TANDEM_RETURN_IF_ERROR(Reserve(buf, host.size(), stream));
  // From pageable memory: staged before returning, so `host` may change after.
  return buf->CopyFromHost(host.data(), host.size(), stream);
}

template <typename T>
Status Download(const T* device, size_t n, T* host, cudaStream_t stream) {
  if (n == 0) return Status::Ok();
  TANDEM_RETURN_IF_ERROR(CheckCuda(cudaMemcpyAsync(host, device, n * sizeof(T), cudaMemcpyDeviceToHost, stream),
                                   "cudaMemcpyAsync(device to host)"));
  return Sync(stream);
}

// Page-locked host memory for device-to-host copies (faster DMA, and
// cudaMemcpyAsync into it is truly asynchronous); grows, never shrinks.
class PinnedBuffer {
 public:
  PinnedBuffer() = default;
  PinnedBuffer(const PinnedBuffer&) = delete;
  PinnedBuffer& operator=(const PinnedBuffer&) = delete;
  ~PinnedBuffer() {
    if (ptr_) cudaFreeHost(ptr_);
  }
  /// At least `bytes` bytes; the old contents are dropped. Growing drains
  /// the stream first (a queued copy may still target the old memory).
  Status Reserve(size_t bytes, cudaStream_t stream) {
    if (bytes <= bytes_) return Status::Ok();
    const size_t want = std::max(bytes, bytes_ * 3 / 2);
    TANDEM_RETURN_IF_ERROR(CheckCuda(cudaStreamSynchronize(stream), "cudaStreamSynchronize"));
    if (ptr_) cudaFreeHost(ptr_);
    ptr_ = nullptr;
    bytes_ = 0;
    TANDEM_RETURN_IF_ERROR(CheckCuda(cudaMallocHost(&ptr_, want), "cudaMallocHost"));
    bytes_ = want;
    return Status::Ok();
  }
  template <typename T>
  T* as(size_t byte_offset = 0) const {
    return reinterpret_cast<T*>(static_cast<char*>(ptr_) + byte_offset);
  }

 private:
  void* ptr_ = nullptr;
  size_t bytes_ = 0;
};

// Rounds a byte offset up so the next array in a staging buffer is aligned.
size_t Align16(size_t bytes) { return (bytes + 15) & ~size_t(15); }

// Free page-locked buffers for mesh chunks, shared by a map and its chunks
// (a chunk may outlive nothing but the map's store; the pool outlives both).
// Keeps at most kMaxFree buffers; the smallest go first.
class PinnedPool {
 public:
  static constexpr size_t kMaxFree = 4;
  ~PinnedPool() {
    for (const auto& f : free_) cudaFreeHost(f.first);
  }
  /// A buffer of at least `need` bytes: a free one that fits, else a new one
  /// 1.5x as large (so a slowly growing need reuses buffers).
  Status Take(size_t need, void** ptr, size_t* bytes) {
    {
      std::lock_guard<std::mutex> lock(mutex_);
      size_t best = free_.size();
      for (size_t i = 0; i < free_.size(); ++i) {
        if (free_[i].second >= need && (best == free_.size() || free_[i].second < free_[best].second)) best = i;
      }
      if (best < free_.size()) {
        *ptr = free_[best].first;
        *bytes = free_[best].second;
        free_.erase(free_.begin() + std::ptrdiff_t(best));
        return Status::Ok();
      }
    }
    const size_t want = std::max<size_t>(need + need / 2, size_t(1) << 20);
    *ptr = nullptr;
    TANDEM_RETURN_IF_ERROR(CheckCuda(cudaHostAlloc(ptr, want, cudaHostAllocPortable), "cudaHostAlloc(mesh chunk)"));
    *bytes = want;
    return Status::Ok();
  }
  void Return(void* ptr, size_t bytes) {
    std::lock_guard<std::mutex> lock(mutex_);
    free_.emplace_back(ptr, bytes);
    if (free_.size() > kMaxFree) {
      auto smallest = std::min_element(free_.begin(), free_.end(),
                                       [](const auto& a, const auto& b) { return a.second < b.second; });
      cudaFreeHost(smallest->first);
      free_.erase(smallest);
    }
  }

 private:
  std::mutex mutex_;
  std::vector<std::pair<void*, size_t>> free_;
};

// One UpdateMesh's block meshes in page-locked memory: per-block records
// (first vertex, vertices, first triangle, triangles), then vertices,
// colours and triangles. Block meshes in the store are views into it.
struct PinnedMeshChunk : internal::MeshChunk {
  std::shared_ptr<PinnedPool> pool;
  void* ptr = nullptr;
  size_t capacity = 0;
  size_t used_bytes = 0;
  mutable size_t num_views = 0;  // views the store took when it was filled (set once, then)
  ~PinnedMeshChunk() override {
    if (ptr) pool->Return(ptr, capacity);
  }
};

// A CUDA event without timing, created on first use.
class Event {
 public:
  Event() = default;
  Event(const Event&) = delete;
  Event& operator=(const Event&) = delete;
  ~Event() {
    if (event_) cudaEventDestroy(event_);
  }
  StatusOr<cudaEvent_t> Get() {
    if (!event_) {
      TANDEM_RETURN_IF_ERROR(CheckCuda(cudaEventCreateWithFlags(&event_, cudaEventDisableTiming), "cudaEventCreate"));
    }
    return event_;
  }

 private:
  cudaEvent_t event_ = nullptr;
};

// Page-locked staging for host-to-device copies that should not make the
// host wait (from pageable memory the driver may synchronise the stream).
// The caller fills it, queues the copy out of it and calls Queued(); the
// next Acquire first waits for that copy (usually long done), so the
// memory is never rewritten under a pending copy.
class PinnedUpload {
 public:
  /// At least `bytes` bytes that no queued copy reads any more.
  StatusOr<char*> Acquire(size_t bytes, cudaStream_t stream) {
    if (pending_) {
      TANDEM_ASSIGN_OR_RETURN(cudaEvent_t done, done_.Get());
      TANDEM_RETURN_IF_ERROR(CheckCuda(cudaEventSynchronize(done), "cudaEventSynchronize(upload staging)"));
      pending_ = false;
    }
    TANDEM_RETURN_IF_ERROR(buffer_.Reserve(bytes, stream));
    return buffer_.as<char>();
  }
  /// A copy out of the buffer is queued on `stream`. Without an event to
  /// wait on (it could not be made or recorded), waits for the stream now,
  /// so the next Acquire cannot rewrite the memory under the copy.
  Status Queued(cudaStream_t stream) {
    auto done = done_.Get();
    Status recorded = done.ok() ? CheckCuda(cudaEventRecord(*done, stream), "cudaEventRecord(upload staging)")
                                : done.status();
    if (recorded.ok()) {
      pending_ = true;
      return recorded;
    }
    (void)cudaStreamSynchronize(stream);
    return recorded;
  }

 private:
  PinnedBuffer buffer_;
  Event done_;
  bool pending_ = false;
};

// Device time of one stage's kernels: timing events recorded around each
// run of kernels (Begin / End) of the stage's last call, summed on request.
class StageTimer {
 public:
  static constexpr int kMaxSpans = 8;
  StageTimer() = default;
  StageTimer(const StageTimer&) = delete;
  StageTimer& operator=(const StageTimer&) = delete;
  ~StageTimer() {
    for (cudaEvent_t e : events_) {
      if (e) cudaEventDestroy(e);
    }
  }
  void Start() {
    spans_ = 0;
    extend_ = false;
    started_ = true;
  }
  Status Begin(cudaStream_t stream) {
    if (spans_ == kMaxSpans) {  // more runs than spans: the last span stretches over them
      extend_ = true;
      return Status::Ok();
    }
    return Record(2 * spans_, stream);
  }
  Status End(cudaStream_t stream) {
    if (extend_) return Record(2 * kMaxSpans - 1, stream);
    TANDEM_RETURN_IF_ERROR(Record(2 * spans_ + 1, stream));
    ++spans_;
    return Status::Ok();
  }
  /// Summed span times (waits for the last events); -1 before any Start.
  StatusOr<double> ElapsedMs() const {
    if (!started_) return -1.0;
    double total = 0;
    for (int i = 0; i < spans_; ++i) {
      TANDEM_RETURN_IF_ERROR(CheckCuda(cudaEventSynchronize(events_[2 * i + 1]), "cudaEventSynchronize(timer)"));
      float ms = 0;
      TANDEM_RETURN_IF_ERROR(
          CheckCuda(cudaEventElapsedTime(&ms, events_[2 * i], events_[2 * i + 1]), "cudaEventElapsedTime"));
      total += double(ms);
    }
    return total;
  }

 private:
  Status Record(int i, cudaStream_t stream) {
    if (!events_[size_t(i)]) {
      TANDEM_RETURN_IF_ERROR(CheckCuda(cudaEventCreate(&events_[size_t(i)]), "cudaEventCreate(timer)"));
    }
    return CheckCuda(cudaEventRecord(events_[size_t(i)], stream), "cudaEventRecord(timer)");
  }
  std::array<cudaEvent_t, 2 * kMaxSpans> events_{};
  int spans_ = 0;
  bool extend_ = false, started_ = false;
};

// "No entry in the store" in CudaTsdfMap::slot_meshes_ (never written).
internal::StoredMesh* NoStoredMesh() {
  static internal::StoredMesh none;
  return &none;
}

// Per dirty block in UpdateMesh's read-back: slot (from the dirty-list
// kernel), then the mesh kernel's record: first vertex, vertices, first
// triangle, triangles. After kMeshMetaInts ints: [0] listed blocks, [1]
// vertices, [2] triangles.
constexpr size_t kMeshItemInts = 5;
constexpr size_t kMeshMetaInts = 4;

Status CheckDevicePointer(const void* p, int device, const char* what) {
  cudaPointerAttributes attr{};
  const cudaError_t err = cudaPointerGetAttributes(&attr, p);
  if (err != cudaSuccess) {
    cudaGetLastError();
    return InvalidArgument(std::string(what) + " is not a CUDA pointer");
  }
  const bool ok = (attr.type == cudaMemoryTypeDevice && attr.device == device) || attr.type == cudaMemoryTypeManaged;
  if (!ok) return InvalidArgument(std::string(what) + " is not device memory of CUDA device " + std::to_string(device));
  return Status::Ok();
}

}  // namespace

struct CudaTsdfMap::Buffers {
  DeviceBuffer<Voxel> pool;  // capacity_blocks * kVoxelsPerBlock
  int capacity_blocks = 0;
  DeviceBuffer<uint64_t> hash_keys;
  DeviceBuffer<int32_t> hash_values;
  int hash_capacity = 0;
  DeviceBuffer<uint64_t> set_keys;  // the frame's touched-block set
  DeviceBuffer<uint64_t> set_list;
  DeviceBuffer<int32_t> set_work;    // 4 ints per touched block already in the table (integrate work items)
  DeviceBuffer<uint64_t> set_fresh;  // touched keys not in the table
  int set_capacity = 0;
  int set_grow_to = 0;  // a larger set for the next frame (set too crowded), or 0
  // [0] touched keys, [1] set overflow, [2] hash insert failures, [3] mesh
  // vertices, [4] mesh triangles, [5] touched blocks in the table, [6] new
  // touched blocks.
  DeviceBuffer<int> counters;

  DeviceBuffer<float> depth;
  DeviceBuffer<Rgb8> color;
  DeviceBuffer<uint64_t> keys;
  DeviceBuffer<int32_t> slots;
  DeviceBuffer<uint8_t> slot_dirty;  // per pool slot (capacity_blocks): mesh dirty, set by the integrate kernel
  DeviceBuffer<uint8_t> host_dirty;  // copy of CudaTsdfMap::slot_mesh_dirty_ (uploaded when a flag is set)

  // Host-result ray-casts: depth, colour right after it, normals (16-byte
  // aligned) in one buffer, so one copy brings them back.
  DeviceBuffer<uint8_t> ray_out;
  PinnedBuffer ray_staging;
  DeviceBuffer<uint64_t> slot_keys;  // copy of CudaTsdfMap::slot_keys_
  PinnedUpload slot_keys_upload;
  PinnedUpload host_dirty_upload;
  DeviceBuffer<int> tiles;           // ray-cast tile starts
  PinnedBuffer staging;              // Integrate's read-back of counters and new keys
  std::shared_ptr<PinnedPool> mesh_pool = std::make_shared<PinnedPool>();
  // Chunks made by UpdateMesh (views in the store keep them alive).
  std::vector<std::weak_ptr<const PinnedMeshChunk>> mesh_chunks;

  DeviceBuffer<float> mesh_vertices;
  DeviceBuffer<uint8_t> mesh_colors;
  DeviceBuffer<int32_t> mesh_triangles;
  DeviceBuffer<int32_t> mesh_meta;    // kMeshMetaInts counters, then kMeshItemInts per dirty block
  DeviceBuffer<int32_t> mesh_blocks;  // x, y, z per dirty block
  PinnedBuffer mesh_meta_staging;     // its read-back

  StageTimer timers[3];  // by CudaTsdfMap::Stage

  ci::HashTableView Table() const {
    return {hash_keys.get(), hash_values.get(), uint32_t(hash_capacity - 1)};
  }
  size_t Bytes() const {
    return pool.bytes() + hash_keys.bytes() + hash_values.bytes() + set_keys.bytes() + set_list.bytes() +
           set_work.bytes() + set_fresh.bytes() +
           counters.bytes() + depth.bytes() + color.bytes() + keys.bytes() + slots.bytes() + slot_dirty.bytes() +
           host_dirty.bytes() + ray_out.bytes() + mesh_vertices.bytes() + mesh_colors.bytes() +
           mesh_triangles.bytes() + mesh_meta.bytes() + mesh_blocks.bytes() + slot_keys.bytes() + tiles.bytes();
  }
};

Status CudaTsdfConfig::Validate() const {
  if (device < 0) return InvalidArgument("cuda tsdf device must be >= 0");
  if (initial_block_capacity < 1) return InvalidArgument("cuda tsdf initial_block_capacity must be >= 1");
  if (max_block_capacity < 0) return InvalidArgument("cuda tsdf max_block_capacity must be >= 0 (0 = no limit)");
  if (max_block_capacity > 0 && initial_block_capacity > max_block_capacity) {
    return InvalidArgument("cuda tsdf initial_block_capacity exceeds max_block_capacity");
  }
  if (!IsPowerOfTwo(hash_capacity) || hash_capacity < 16) {
    return InvalidArgument("cuda tsdf hash_capacity must be a power of two >= 16");
  }
  if (!IsPowerOfTwo(max_hash_capacity) || max_hash_capacity < hash_capacity || max_hash_capacity > (1 << 30)) {
    return InvalidArgument("cuda tsdf max_hash_capacity must be a power of two in [hash_capacity, 2^30]");
  }
  if (!IsPowerOfTwo(touched_capacity) || touched_capacity < 16 || touched_capacity > (1 << 30)) {
    return InvalidArgument("cuda tsdf touched_capacity must be a power of two in [16, 2^30]");
  }
  return Status::Ok();
}

bool CudaTsdfAvailable() {
  if (cuda::QueryDevices().empty()) return false;
  return ci::KernelsRunnable();
}

CudaTsdfMap::CudaTsdfMap(const TsdfOptions& options, const CudaTsdfConfig& config)
    : options_(options), config_(config), buffers_(std::make_unique<Buffers>()) {}

CudaTsdfMap::~CudaTsdfMap() {
  DeviceScope scope(config_.device);
  if (stream_) cudaStreamSynchronize(stream_);
  meshes_.clear();   // returns the mesh chunks to the pool
  buffers_.reset();  // before the owned stream goes
}

StatusOr<std::unique_ptr<CudaTsdfMap>> CudaTsdfMap::Create(const TsdfOptions& options, const CudaTsdfConfig& config) {
  TANDEM_RETURN_IF_ERROR(options.Validate());
  TANDEM_RETURN_IF_ERROR(config.Validate());
  if (config.max_block_capacity > 0 && options.max_blocks > config.max_block_capacity) {
    return InvalidArgument("tsdf max_blocks (" + std::to_string(options.max_blocks) +
                           ") exceeds cuda tsdf max_block_capacity (" + std::to_string(config.max_block_capacity) + ")");
  }
  int count = 0;
  if (cudaGetDeviceCount(&count) != cudaSuccess) {
    cudaGetLastError();
    count = 0;
  }
  if (config.device >= count) {
    return InvalidArgument("cuda tsdf device " + std::to_string(config.device) + " does not exist (" +
                           std::to_string(count) + " CUDA devices)");
  }
  std::unique_ptr<CudaTsdfMap> map(new CudaTsdfMap(options, config));
  TANDEM_RETURN_IF_ERROR(map->Init());
  return map;
}

Status CudaTsdfMap::Init() {
  TANDEM_DEVICE_SCOPE(config_.device);
  if (config_.stream) {
    stream_ = config_.stream;
  } else {
    TANDEM_ASSIGN_OR_RETURN(owned_stream_, cuda::Stream::Create());
    stream_ = owned_stream_.get();
  }
  Buffers& b = *buffers_;
  b.capacity_blocks = config_.initial_block_capacity;
  TANDEM_ASSIGN_OR_RETURN(b.pool, DeviceBuffer<Voxel>::Allocate(size_t(b.capacity_blocks) * kVoxelsPerBlock));
  TANDEM_ASSIGN_OR_RETURN(b.slot_dirty, DeviceBuffer<uint8_t>::Allocate(size_t(b.capacity_blocks)));
  TANDEM_CUDA_RETURN_IF_ERROR(cudaMemsetAsync(b.slot_dirty.get(), 0, b.slot_dirty.bytes(), stream_));
  b.hash_capacity = config_.hash_capacity;
  TANDEM_ASSIGN_OR_RETURN(b.hash_keys, DeviceBuffer<uint64_t>::Allocate(size_t(b.hash_capacity)));
  TANDEM_ASSIGN_OR_RETURN(b.hash_values, DeviceBuffer<int32_t>::Allocate(size_t(b.hash_capacity)));
  TANDEM_CUDA_RETURN_IF_ERROR(ci::ClearHashKeys(b.hash_keys.get(), size_t(b.hash_capacity), stream_));
  b.set_capacity = config_.touched_capacity;
  TANDEM_ASSIGN_OR_RETURN(b.set_keys, DeviceBuffer<uint64_t>::Allocate(size_t(b.set_capacity)));
  TANDEM_ASSIGN_OR_RETURN(b.set_list, DeviceBuffer<uint64_t>::Allocate(size_t(b.set_capacity)));
  TANDEM_ASSIGN_OR_RETURN(b.set_work, DeviceBuffer<int32_t>::Allocate(4 * size_t(b.set_capacity)));
  TANDEM_ASSIGN_OR_RETURN(b.set_fresh, DeviceBuffer<uint64_t>::Allocate(size_t(b.set_capacity)));
  TANDEM_ASSIGN_OR_RETURN(b.counters, DeviceBuffer<int>::Allocate(8));
  TANDEM_CUDA_RETURN_IF_ERROR(cudaMemsetAsync(b.counters.get(), 0, b.counters.bytes(), stream_));

  // The marching-cubes table, flattened for constant memory.
  const auto& cases = CubeCases();
  std::vector<uint8_t> num_triangles(256, 0), edges(256 * 12 * 3, 0);
  for (int m = 0; m < 256; ++m) {
    num_triangles[m] = cases[m].num_triangles;
    for (int t = 0; t < cases[m].num_triangles; ++t) {
      for (int j = 0; j < 3; ++j) edges[(m * 12 + t) * 3 + j] = cases[m].edges[t][j];
    }
  }
  int corners[24];
  for (int e = 0; e < 12; ++e) {
    corners[2 * e] = kEdgeCorners[e][0];
    corners[2 * e + 1] = kEdgeCorners[e][1];
  }
  TANDEM_CUDA_RETURN_IF_ERROR(ci::UploadCubeCases(num_triangles.data(), edges.data(), corners, stream_));
  return Sync(stream_);
}

size_t CudaTsdfMap::device_bytes() const { return buffers_->Bytes(); }

std::vector<BlockIndex> CudaTsdfMap::BlockIndices() const {
  std::vector<BlockIndex> out;
  out.reserve(blocks_.size());
  for (const auto& kv : blocks_) out.push_back(UnpackBlock(kv.first));
  std::sort(out.begin(), out.end());
  return out;
}

int CudaTsdfMap::AllocateSlot(uint64_t key) {
  int slot;
  if (!free_slots_.empty()) {
    slot = free_slots_.back();
    free_slots_.pop_back();
  } else {
    slot = slots_used_++;
    slot_keys_.resize(size_t(slots_used_), ci::kEmptyKey);
    slot_mesh_dirty_.resize(size_t(slots_used_), 0);
    slot_meshes_.resize(size_t(slots_used_), nullptr);
  }
  slot_keys_[size_t(slot)] = key;
  slot_mesh_dirty_[size_t(slot)] = 0;  // as the CPU's AllocateBlock: clean until integrated
  slot_meshes_[size_t(slot)] = nullptr;
  SlotKeyChanged(size_t(slot));
  return slot;
}

void CudaTsdfMap::SlotKeyChanged(size_t slot) {
  if (slot_keys_stale_lo_ >= slot_keys_stale_hi_) {
    slot_keys_stale_lo_ = slot;
    slot_keys_stale_hi_ = slot + 1;
  } else {
    slot_keys_stale_lo_ = std::min(slot_keys_stale_lo_, slot);
    slot_keys_stale_hi_ = std::max(slot_keys_stale_hi_, slot + 1);
  }
}

Status CudaTsdfMap::UploadSlotKeys() {
  Buffers& b = *buffers_;
  const size_t n = slot_keys_.size();
  if (b.slot_keys.size() < n) {
    TANDEM_RETURN_IF_ERROR(Reserve(&b.slot_keys, n, stream_));  // new memory: all of it
    slot_keys_stale_lo_ = 0;
    slot_keys_stale_hi_ = n;
  }
  const size_t lo = slot_keys_stale_lo_, hi = std::min(slot_keys_stale_hi_, n);
  if (lo >= hi) return Status::Ok();
  const size_t bytes = (hi - lo) * sizeof(uint64_t);
  TANDEM_ASSIGN_OR_RETURN(char* staged, b.slot_keys_upload.Acquire(bytes, stream_));
  std::memcpy(staged, slot_keys_.data() + lo, bytes);
  TANDEM_CUDA_RETURN_IF_ERROR(cudaMemcpyAsync(b.slot_keys.get() + lo, staged, bytes, cudaMemcpyHostToDevice, stream_));
  TANDEM_RETURN_IF_ERROR(b.slot_keys_upload.Queued(stream_));
  slot_keys_stale_lo_ = slot_keys_stale_hi_ = 0;
  return Status::Ok();
}

void CudaTsdfMap::TimerStart(Stage stage) {
  if (kernel_timing_) buffers_->timers[int(stage)].Start();
}
Status CudaTsdfMap::TimerBegin(Stage stage) {
  return kernel_timing_ ? buffers_->timers[int(stage)].Begin(stream_) : Status::Ok();
}
Status CudaTsdfMap::TimerEnd(Stage stage) {
  return kernel_timing_ ? buffers_->timers[int(stage)].End(stream_) : Status::Ok();
}

StatusOr<CudaKernelTimes> CudaTsdfMap::kernel_times() const {
  TANDEM_DEVICE_SCOPE(config_.device);
  CudaKernelTimes t;
  TANDEM_ASSIGN_OR_RETURN(t.integrate_ms, buffers_->timers[int(Stage::kIntegrate)].ElapsedMs());
  TANDEM_ASSIGN_OR_RETURN(t.raycast_ms, buffers_->timers[int(Stage::kRaycast)].ElapsedMs());
  TANDEM_ASSIGN_OR_RETURN(t.mesh_ms, buffers_->timers[int(Stage::kMesh)].ElapsedMs());
  return t;
}

void CudaTsdfMap::MarkMeshDirty(const BlockIndex& b) {
  // Cubes of block b - d read voxels of b for d in {0, 1}^3.
  for (int dz = 0; dz < 2; ++dz) {
    for (int dy = 0; dy < 2; ++dy) {
      for (int dx = 0; dx < 2; ++dx) {
        auto it = blocks_.find(PackBlock({b.x - dx, b.y - dy, b.z - dz}));
        if (it != blocks_.end()) {
          slot_mesh_dirty_[size_t(it->second.slot)] = 1;
          host_dirty_pending_ = true;
        }
      }
    }
  }
}

void CudaTsdfMap::RemoveBlock(uint64_t key) {
  auto it = blocks_.find(key);
  if (it == blocks_.end()) return;
  free_slots_.push_back(it->second.slot);
  slot_keys_[size_t(it->second.slot)] = ci::kEmptyKey;
  slot_mesh_dirty_[size_t(it->second.slot)] = 0;
  slot_meshes_[size_t(it->second.slot)] = nullptr;
  SlotKeyChanged(size_t(it->second.slot));
  blocks_.erase(it);
  const BlockIndex index = UnpackBlock(key);
  auto m = meshes_.find(index);
  if (m != meshes_.end()) {
    m->second.version = UINT64_MAX;  // "removed, pending", as the CPU map
    removed_pending_.push_back(index);
  }
  MarkMeshDirty(index);
}

Status CudaTsdfMap::EnsurePoolCapacity(int slots) {
  Buffers& b = *buffers_;
  if (slots <= b.capacity_blocks) return Status::Ok();
  int capacity = std::max(slots, b.capacity_blocks * 2);
  if (config_.max_block_capacity > 0) capacity = std::min(capacity, config_.max_block_capacity);
  TANDEM_ASSIGN_OR_RETURN(DeviceBuffer<Voxel> pool, DeviceBuffer<Voxel>::Allocate(size_t(capacity) * kVoxelsPerBlock));
  TANDEM_ASSIGN_OR_RETURN(DeviceBuffer<uint8_t> dirty, DeviceBuffer<uint8_t>::Allocate(size_t(capacity)));
  TANDEM_CUDA_RETURN_IF_ERROR(cudaMemsetAsync(dirty.get(), 0, dirty.bytes(), stream_));
  if (slots_used_ > 0) {
    TANDEM_CUDA_RETURN_IF_ERROR(cudaMemcpyAsync(pool.get(), b.pool.get(),
                                                size_t(slots_used_) * kVoxelsPerBlock * sizeof(Voxel),
                                                cudaMemcpyDeviceToDevice, stream_));
    TANDEM_CUDA_RETURN_IF_ERROR(cudaMemcpyAsync(dirty.get(), b.slot_dirty.get(), size_t(slots_used_),
                                                cudaMemcpyDeviceToDevice, stream_));
  }
  TANDEM_RETURN_IF_ERROR(Sync(stream_));  // the old pool is freed next
  b.pool = std::move(pool);
  b.slot_dirty = std::move(dirty);
  b.capacity_blocks = capacity;
  return Status::Ok();
}

Status CudaTsdfMap::RebuildHashTable(int capacity) {
  Buffers& b = *buffers_;
  if (capacity != b.hash_capacity) {
    // New arrays first, so a failed allocation leaves the old table intact.
    TANDEM_ASSIGN_OR_RETURN(DeviceBuffer<uint64_t> keys, DeviceBuffer<uint64_t>::Allocate(size_t(capacity)));
    TANDEM_ASSIGN_OR_RETURN(DeviceBuffer<int32_t> values, DeviceBuffer<int32_t>::Allocate(size_t(capacity)));
    TANDEM_RETURN_IF_ERROR(Sync(stream_));  // the old table is freed next
    b.hash_keys = std::move(keys);
    b.hash_values = std::move(values);
    b.hash_capacity = capacity;
  }
  TANDEM_CUDA_RETURN_IF_ERROR(ci::ClearHashKeys(b.hash_keys.get(), size_t(capacity), stream_));
  hash_tombstones_ = 0;
  std::vector<uint64_t> keys;
  std::vector<int32_t> slots;
  keys.reserve(blocks_.size());
  slots.reserve(blocks_.size());
  for (const auto& kv : blocks_) {
    keys.push_back(kv.first);
    slots.push_back(kv.second.slot);
  }
  TANDEM_RETURN_IF_ERROR(Upload(&b.keys, keys, stream_));
  TANDEM_RETURN_IF_ERROR(Upload(&b.slots, slots, stream_));
  TANDEM_CUDA_RETURN_IF_ERROR(ci::HashInsert(b.Table(), b.keys.get(), b.slots.get(), int(keys.size()),
                                             b.counters.get() + 2, stream_));
  return Status::Ok();
}

// Replaces the touched-block set and its lists by ones of `capacity`
// entries (the old contents are dropped).
Status CudaTsdfMap::GrowTouchedSet(int capacity) {
  Buffers& b = *buffers_;
  TANDEM_ASSIGN_OR_RETURN(DeviceBuffer<uint64_t> set_keys, DeviceBuffer<uint64_t>::Allocate(size_t(capacity)));
  TANDEM_ASSIGN_OR_RETURN(DeviceBuffer<uint64_t> set_list, DeviceBuffer<uint64_t>::Allocate(size_t(capacity)));
  TANDEM_ASSIGN_OR_RETURN(DeviceBuffer<int32_t> set_work, DeviceBuffer<int32_t>::Allocate(4 * size_t(capacity)));
  TANDEM_ASSIGN_OR_RETURN(DeviceBuffer<uint64_t> set_fresh, DeviceBuffer<uint64_t>::Allocate(size_t(capacity)));
  TANDEM_RETURN_IF_ERROR(Sync(stream_));  // the old set is freed next
  b.set_keys = std::move(set_keys);
  b.set_list = std::move(set_list);
  b.set_work = std::move(set_work);
  b.set_fresh = std::move(set_fresh);
  b.set_capacity = capacity;
  return Status::Ok();
}

Status CudaTsdfMap::CollectTouched(const float* depth, const PinholeCamera& camera, const SE3& T_world_cam,
                                   TouchedBlocks* touched) {
  Buffers& b = *buffers_;
  if (b.set_grow_to > b.set_capacity) TANDEM_RETURN_IF_ERROR(GrowTouchedSet(b.set_grow_to));
  b.set_grow_to = 0;
  const float trunc = options_.truncation_m;
  const float bs = options_.block_size_m();
  ci::CollectParams p;
  p.depth = depth;
  p.camera = ToPinhole(camera);
  p.T_world_cam = ToRigid(T_world_cam.rotation().cast<float>(), T_world_cam.translation().cast<float>());
  p.min_depth = std::max(options_.min_depth_m, 1e-6f);
  p.max_depth = options_.max_depth_m;
  p.truncation = trunc;
  p.block_size = bs;
  p.samples = int(std::ceil(2.0f * trunc / (0.5f * bs))) + 1;
  p.table = b.Table();
  // Distinct keys cannot exceed pixels * samples: a set twice that size never overflows.
  const size_t bound = size_t(camera.width) * size_t(camera.height) * size_t(p.samples);
  constexpr size_t kCounterBytes = 16 * sizeof(int);
  for (;;) {
    p.set = {b.set_keys.get(), nullptr, uint32_t(b.set_capacity - 1)};
    p.list = b.set_list.get();
    p.list_capacity = b.set_capacity;
    p.work = b.set_work.get();
    p.fresh = b.set_fresh.get();
    p.counters = b.counters.get();
    // One round trip: the counters and (speculatively) the first new keys,
    // as many as a few frames like the last ones bring.
    const size_t guess = std::min(size_t(b.set_capacity), std::max<size_t>(4096, 2 * fresh_hint_));
    TANDEM_RETURN_IF_ERROR(b.staging.Reserve(kCounterBytes + guess * sizeof(uint64_t), stream_));
    TANDEM_RETURN_IF_ERROR(TimerBegin(Stage::kIntegrate));
    TANDEM_CUDA_RETURN_IF_ERROR(ci::ClearHashKeys(b.set_keys.get(), size_t(b.set_capacity), stream_));
    TANDEM_CUDA_RETURN_IF_ERROR(cudaMemsetAsync(b.counters.get(), 0, 2 * sizeof(int), stream_));
    TANDEM_CUDA_RETURN_IF_ERROR(cudaMemsetAsync(b.counters.get() + 5, 0, 2 * sizeof(int), stream_));
    TANDEM_CUDA_RETURN_IF_ERROR(ci::CollectBlocks(p, stream_));
    TANDEM_RETURN_IF_ERROR(TimerEnd(Stage::kIntegrate));
    TANDEM_CUDA_RETURN_IF_ERROR(cudaMemcpyAsync(b.staging.as<int>(), b.counters.get(), 7 * sizeof(int),
                                                cudaMemcpyDeviceToHost, stream_));
    TANDEM_CUDA_RETURN_IF_ERROR(cudaMemcpyAsync(b.staging.as<uint64_t>(kCounterBytes), b.set_fresh.get(),
                                                guess * sizeof(uint64_t), cudaMemcpyDeviceToHost, stream_));
    TANDEM_RETURN_IF_ERROR(Sync(stream_));
    int counters[7];
    std::memcpy(counters, b.staging.as<int>(), sizeof(counters));
    if (counters[2] != 0) {
      return Internal("CUDA TSDF hash table: " + std::to_string(counters[2]) +
                      " block insertions found no free entry (the map is inconsistent)");
    }
    const bool overflow = counters[1] != 0;
    if (!overflow) {
      const size_t num_fresh = size_t(counters[6]);
      if (counters[5] < 0 || num_fresh + size_t(counters[5]) != size_t(counters[0]) ||
          size_t(counters[0]) > size_t(b.set_capacity)) {
        return Internal("CUDA TSDF: touched-block counts disagree (" + std::to_string(counters[0]) + " touched, " +
                        std::to_string(counters[5]) + " in the table, " + std::to_string(num_fresh) + " new)");
      }
      touched->num_touched = size_t(counters[0]);
      touched->num_existing = size_t(counters[5]);
      const uint64_t* got = b.staging.as<uint64_t>(kCounterBytes);
      touched->fresh.assign(got, got + std::min(num_fresh, guess));
      if (num_fresh > guess) {
        touched->fresh.resize(num_fresh);
        TANDEM_RETURN_IF_ERROR(Download(b.set_fresh.get() + guess, num_fresh - guess, touched->fresh.data() + guess,
                                        stream_));
      }
      fresh_hint_ = num_fresh;
    }
    // Keep the set at most half full so probes stay short.
    const bool crowded = size_t(counters[0]) * 2 > size_t(b.set_capacity);
    if (overflow || crowded) {
      if (size_t(b.set_capacity) >= 2 * bound || b.set_capacity >= (1 << 30)) {
        if (overflow) return Internal("CUDA TSDF: the touched-block set overflowed at its largest size");
        return Status::Ok();
      }
      // An overflow hides the real count: grow 8x and collect again.
      const size_t target = overflow ? 8 * size_t(b.set_capacity) : 4 * size_t(counters[0]);
      int capacity = b.set_capacity;
      while (capacity < (1 << 30) && size_t(capacity) < target) capacity *= 2;
      if (!overflow) {
        // This frame's work items are in the current lists: grow before the next frame.
        b.set_grow_to = capacity;
        return Status::Ok();
      }
      TANDEM_RETURN_IF_ERROR(GrowTouchedSet(capacity));
    }
    if (!overflow) return Status::Ok();
  }
}

StatusOr<IntegrateStats> CudaTsdfMap::Integrate(const DepthMap& depth, const ImageRgb* color,
                                                const PinholeCamera& camera, const SE3& T_world_cam) {
  TANDEM_RETURN_IF_ERROR(camera.Validate());
  if (depth.width() != camera.width || depth.height() != camera.height) {
    return InvalidArgument("depth map is " + std::to_string(depth.width()) + "x" + std::to_string(depth.height()) +
                           " but the camera is " + std::to_string(camera.width) + "x" + std::to_string(camera.height));
  }
  if (color && (color->width() != depth.width() || color->height() != depth.height())) {
    return InvalidArgument("colour image size differs from the depth map's");
  }
  if (!FinitePose(T_world_cam)) return InvalidArgument("camera pose is not finite");
  TANDEM_DEVICE_SCOPE(config_.device);
  Buffers& b = *buffers_;
  TANDEM_RETURN_IF_ERROR(Upload(&b.depth, depth.pixels(), stream_));
  if (color) TANDEM_RETURN_IF_ERROR(Upload(&b.color, color->pixels(), stream_));
  return IntegrateOnDevice(b.depth.get(), color ? reinterpret_cast<const uint8_t*>(b.color.get()) : nullptr, camera,
                           T_world_cam);
}

StatusOr<IntegrateStats> CudaTsdfMap::Integrate(const float* depth_device, const Rgb8* color_device,
                                                const PinholeCamera& camera, const SE3& T_world_cam) {
  TANDEM_RETURN_IF_ERROR(camera.Validate());
  if (!depth_device) return InvalidArgument("depth_device is null");
  if (!FinitePose(T_world_cam)) return InvalidArgument("camera pose is not finite");
  TANDEM_DEVICE_SCOPE(config_.device);
  TANDEM_RETURN_IF_ERROR(CheckDevicePointer(depth_device, config_.device, "depth_device"));
  if (color_device) TANDEM_RETURN_IF_ERROR(CheckDevicePointer(color_device, config_.device, "color_device"));
  TANDEM_ASSIGN_OR_RETURN(IntegrateStats stats, IntegrateOnDevice(depth_device, reinterpret_cast<const uint8_t*>(color_device),
                                                                  camera, T_world_cam));
  // The caller's buffers may be reused once this returns.
  TANDEM_RETURN_IF_ERROR(Sync(stream_));
  return stats;
}

StatusOr<IntegrateStats> CudaTsdfMap::IntegrateOnDevice(const float* depth, const uint8_t* color,
                                                        const PinholeCamera& camera, const SE3& T_world_cam) {
  Buffers& b = *buffers_;
  TimerStart(Stage::kIntegrate);
  // 1. Blocks in the truncation band (deduplicated on the device, listed
  // in no fixed order). Existing ones became work items (slot, x, y, z) on
  // the device; only the new keys come back, sorted here so slots are
  // assigned deterministically.
  TouchedBlocks touched_blocks;
  TANDEM_RETURN_IF_ERROR(CollectTouched(depth, camera, T_world_cam, &touched_blocks));
  IntegrateStats stats;
  stats.blocks_touched = touched_blocks.num_touched;
  std::vector<uint64_t> fresh = std::move(touched_blocks.fresh);
  std::sort(fresh.begin(), fresh.end());

  // 2. The memory budget, as TsdfMap::Integrate; ties in distance go to the
  // lower block index (the CPU map leaves them to hash order).
  const float bs = options_.block_size_m();
  const Vec3f cam = T_world_cam.translation().cast<float>();
  auto dist2 = [&](uint64_t key) {
    const BlockIndex bi = UnpackBlock(key);
    const Vec3f c((bi.x + 0.5f) * bs, (bi.y + 0.5f) * bs, (bi.z + 0.5f) * bs);
    return (c - cam).squaredNorm();
  };
  std::vector<uint64_t> evict;
  size_t refused = 0;
  if (options_.max_blocks > 0 && blocks_.size() + fresh.size() > size_t(options_.max_blocks)) {
    size_t need = blocks_.size() + fresh.size() - size_t(options_.max_blocks);
    if (options_.budget_policy == BudgetPolicy::kEvictFarthest) {
      // Only here is the whole touched list needed on the host.
      std::vector<uint64_t> touched(touched_blocks.num_touched);
      TANDEM_RETURN_IF_ERROR(Download(b.set_list.get(), touched.size(), touched.data(), stream_));
      std::sort(touched.begin(), touched.end());  // for the look-ups below
      std::vector<std::pair<float, uint64_t>> candidates;
      for (const auto& kv : blocks_) {
        if (!std::binary_search(touched.begin(), touched.end(), kv.first)) candidates.emplace_back(dist2(kv.first), kv.first);
      }
      const size_t n = std::min(need, candidates.size());
      std::partial_sort(candidates.begin(), candidates.begin() + n, candidates.end(), [](const auto& x, const auto& y) {
        return x.first != y.first ? x.first > y.first : x.second < y.second;
      });
      for (size_t i = 0; i < n; ++i) evict.push_back(candidates[i].second);
      need -= n;
    }
    if (need > 0) {
      // Keep the blocks nearest the camera; refuse the farthest.
      std::vector<std::pair<float, uint64_t>> order;
      order.reserve(fresh.size());
      for (uint64_t k : fresh) order.emplace_back(dist2(k), k);
      std::sort(order.begin(), order.end());
      order.resize(order.size() - need);
      fresh.clear();
      for (const auto& o : order) fresh.push_back(o.second);
      std::sort(fresh.begin(), fresh.end());
      refused = need;
    }
  }

  // 3. Capacity checks before anything changes, so a failure leaves the map
  // as it was.
  const size_t live_after = blocks_.size() - evict.size() + fresh.size();
  const size_t reusable = free_slots_.size() + evict.size();
  const size_t slots_after = size_t(slots_used_) + (fresh.size() > reusable ? fresh.size() - reusable : 0);
  if (config_.max_block_capacity > 0 && slots_after > size_t(config_.max_block_capacity)) {
    return ResourceExhausted("CUDA TSDF pool full: " + std::to_string(slots_after) +
                             " blocks needed, cuda tsdf max_block_capacity is " +
                             std::to_string(config_.max_block_capacity) + " (set tsdf max_blocks for a budget)");
  }
  int hash_capacity = b.hash_capacity;
  const size_t occupied_after = blocks_.size() + size_t(hash_tombstones_) + fresh.size();
  const bool rebuild = occupied_after * 2 > size_t(hash_capacity);
  if (rebuild) {
    while (live_after * 2 > size_t(hash_capacity) && hash_capacity < config_.max_hash_capacity) hash_capacity *= 2;
    if (live_after * 8 > size_t(hash_capacity) * 7) {
      return ResourceExhausted("CUDA TSDF hash table full: " + std::to_string(live_after) +
                               " blocks do not fit cuda tsdf max_hash_capacity " +
                               std::to_string(config_.max_hash_capacity));
    }
  }
  TANDEM_RETURN_IF_ERROR(EnsurePoolCapacity(int(slots_after)));

  // 4. Apply: evict, allocate, update the device table.
  for (uint64_t k : evict) RemoveBlock(k);
  std::vector<int32_t> fresh_slots;
  fresh_slots.reserve(fresh.size());
  for (uint64_t k : fresh) {
    const int slot = AllocateSlot(k);
    blocks_[k] = BlockInfo{slot};
    fresh_slots.push_back(slot);
  }
  stats.blocks_allocated = fresh.size();
  stats.blocks_evicted = evict.size();
  stats.blocks_refused = refused;
  TANDEM_RETURN_IF_ERROR(Upload(&b.slots, fresh_slots, stream_));
  if (!fresh_slots.empty()) {
    TANDEM_RETURN_IF_ERROR(TimerBegin(Stage::kIntegrate));
    TANDEM_CUDA_RETURN_IF_ERROR(ci::ResetBlocks(reinterpret_cast<ci::GpuVoxel*>(b.pool.get()), b.slot_dirty.get(),
                                                b.slots.get(), int(fresh_slots.size()), stream_));
    TANDEM_RETURN_IF_ERROR(TimerEnd(Stage::kIntegrate));
  }
  if (rebuild) {
    // Timed with its uploads (rare: the table grows or sheds tombstones).
    TANDEM_RETURN_IF_ERROR(TimerBegin(Stage::kIntegrate));
    TANDEM_RETURN_IF_ERROR(RebuildHashTable(hash_capacity));
    TANDEM_RETURN_IF_ERROR(TimerEnd(Stage::kIntegrate));
  } else {
    if (!evict.empty()) {
      TANDEM_RETURN_IF_ERROR(Upload(&b.keys, evict, stream_));
      TANDEM_RETURN_IF_ERROR(TimerBegin(Stage::kIntegrate));
      TANDEM_CUDA_RETURN_IF_ERROR(ci::HashErase(b.Table(), b.keys.get(), int(evict.size()), stream_));
      TANDEM_RETURN_IF_ERROR(TimerEnd(Stage::kIntegrate));
      hash_tombstones_ += int(evict.size());
    }
    if (!fresh.empty()) {
      // b.slots still holds fresh_slots (uploaded above, same order as fresh).
      TANDEM_RETURN_IF_ERROR(Upload(&b.keys, fresh, stream_));
      TANDEM_RETURN_IF_ERROR(TimerBegin(Stage::kIntegrate));
      TANDEM_CUDA_RETURN_IF_ERROR(
          ci::HashInsert(b.Table(), b.keys.get(), b.slots.get(), int(fresh.size()), b.counters.get() + 2, stream_));
      TANDEM_RETURN_IF_ERROR(TimerEnd(Stage::kIntegrate));
    }
  }

  // 5. Update every voxel of the band's blocks. The new blocks' work items
  // go after the device-made ones. The kernel marks the mesh dirtiness on
  // the device (merged in at UpdateMesh), so nothing is read back:
  // Integrate returns with the update queued on the stream.
  const size_t num_existing = touched_blocks.num_existing;
  if (!fresh.empty()) {
    std::vector<int32_t> fresh_work;
    fresh_work.reserve(4 * fresh.size());
    for (size_t i = 0; i < fresh.size(); ++i) {
      const BlockIndex bi = UnpackBlock(fresh[i]);
      fresh_work.insert(fresh_work.end(), {fresh_slots[i], bi.x, bi.y, bi.z});
    }
    // num_existing + fresh <= touched <= set capacity: within set_work.
    TANDEM_CUDA_RETURN_IF_ERROR(cudaMemcpyAsync(b.set_work.get() + 4 * num_existing, fresh_work.data(),
                                                fresh_work.size() * sizeof(int32_t), cudaMemcpyHostToDevice, stream_));
  }
  const size_t num_work = num_existing + fresh.size();
  if (num_work == 0) return stats;
  const Eigen::Matrix3f R_wc = T_world_cam.rotation().cast<float>();
  const Vec3f t_wc = T_world_cam.translation().cast<float>();
  const Eigen::Matrix3f R_cw = R_wc.transpose();
  const Vec3f t_cw = -(R_cw * t_wc);
  ci::IntegrateParams p;
  p.pool = reinterpret_cast<ci::GpuVoxel*>(b.pool.get());
  p.slot_dirty = b.slot_dirty.get();
  p.table = b.Table();
  p.work = b.set_work.get();
  p.num_work = int(num_work);
  p.depth = depth;
  p.color = color;
  p.camera = ToPinhole(camera);
  p.T_cam_world = ToRigid(R_cw, t_cw);
  p.voxel_size = options_.voxel_size_m;
  p.block_size = bs;
  p.truncation = options_.truncation_m;
  p.min_depth = std::max(options_.min_depth_m, 1e-6f);
  p.max_depth = options_.max_depth_m;
  p.max_weight = options_.max_weight;
  TANDEM_RETURN_IF_ERROR(TimerBegin(Stage::kIntegrate));
  TANDEM_CUDA_RETURN_IF_ERROR(ci::IntegrateBlocks(p, stream_));
  TANDEM_RETURN_IF_ERROR(TimerEnd(Stage::kIntegrate));
  return stats;
}

Status CudaTsdfMap::Raycast(const PinholeCamera& camera, const SE3& T_world_cam, const RaycastOptions& ro,
                            const RaycastDeviceOutput& out) {
  TANDEM_RETURN_IF_ERROR(camera.Validate());
  if (!FinitePose(T_world_cam)) return InvalidArgument("camera pose is not finite");
  if (!(ro.min_depth_m > 0 && ro.max_depth_m > ro.min_depth_m)) {
    return InvalidArgument("ray-cast depth range needs 0 < min_depth_m < max_depth_m");
  }
  if (!out.depth) return InvalidArgument("ray-cast output depth is null");
  TANDEM_DEVICE_SCOPE(config_.device);
  Buffers& b = *buffers_;
  TimerStart(Stage::kRaycast);
  // The tile pass of TsdfMap::Raycast: where each tile's rays can first
  // meet a block (the march starts there; the result is that of a march
  // from min_depth_m, as on the CPU).
  const int tiles_x = (camera.width + ci::kTileSide - 1) / ci::kTileSide;
  const int tiles_y = (camera.height + ci::kTileSide - 1) / ci::kTileSide;
  TANDEM_RETURN_IF_ERROR(Reserve(&b.tiles, size_t(tiles_x) * size_t(tiles_y), stream_));
  TANDEM_RETURN_IF_ERROR(UploadSlotKeys());
  TANDEM_RETURN_IF_ERROR(TimerBegin(Stage::kRaycast));
  TANDEM_CUDA_RETURN_IF_ERROR(
      cudaMemsetAsync(b.tiles.get(), ci::kNoTileByte, size_t(tiles_x) * size_t(tiles_y) * sizeof(int), stream_));
  if (!blocks_.empty()) {
    const Eigen::Matrix3f R_cw = T_world_cam.rotation().cast<float>().transpose();
    ci::TileStartParams tp;
    tp.keys = b.slot_keys.get();
    tp.num_keys = slots_used_;
    tp.camera = ToPinhole(camera);
    tp.T_cam_world = ToRigid(R_cw, T_world_cam.translation().cast<float>());
    tp.block_size = options_.block_size_m();
    tp.min_depth = ro.min_depth_m;
    tp.max_depth = ro.max_depth_m;
    tp.tiles = b.tiles.get();
    tp.tiles_x = tiles_x;
    tp.tiles_y = tiles_y;
    TANDEM_CUDA_RETURN_IF_ERROR(ci::TileStarts(tp, stream_));
  }
  ci::RaycastParams p;
  p.tiles = b.tiles.get();
  p.table = b.Table();
  p.pool = reinterpret_cast<const ci::GpuVoxel*>(b.pool.get());
  p.camera = ToPinhole(camera);
  p.T_world_cam = ToRigid(T_world_cam.rotation().cast<float>(), T_world_cam.translation().cast<float>());
  p.voxel_size = options_.voxel_size_m;
  p.inv_voxel_size = 1.0f / options_.voxel_size_m;
  p.block_size = options_.block_size_m();
  p.truncation = options_.truncation_m;
  p.min_depth = ro.min_depth_m;
  p.max_depth = ro.max_depth_m;
  p.depth = out.depth;
  p.color = ro.compute_color ? reinterpret_cast<uint8_t*>(out.color) : nullptr;
  p.normals = ro.compute_normals ? out.normals_world : nullptr;
  TANDEM_RETURN_IF_ERROR(CheckCuda(ci::Raycast(p, stream_), "ray-cast kernel launch"));
  return TimerEnd(Stage::kRaycast);
}

StatusOr<RaycastResult> CudaTsdfMap::Raycast(const PinholeCamera& camera, const SE3& T_world_cam,
                                             const RaycastOptions& ro) {
  TANDEM_RETURN_IF_ERROR(camera.Validate());
  TANDEM_DEVICE_SCOPE(config_.device);
  Buffers& b = *buffers_;
  const size_t n = size_t(camera.width) * size_t(camera.height);
  // Depth, then colour right after it (7 bytes a pixel), then normals: one
  // device buffer and one copy into one pinned buffer, both grow-only.
  const size_t depth_bytes = n * sizeof(float);
  const size_t color_bytes = ro.compute_color ? n * sizeof(Rgb8) : 0;
  const size_t normals_offset = Align16(depth_bytes + color_bytes);
  const size_t normal_bytes = ro.compute_normals ? 3 * n * sizeof(float) : 0;
  const size_t total_bytes = ro.compute_normals ? normals_offset + normal_bytes : depth_bytes + color_bytes;
  // Sized (and so synchronised, if they grow) before the kernels go.
  TANDEM_RETURN_IF_ERROR(Reserve(&b.ray_out, total_bytes, stream_));
  TANDEM_RETURN_IF_ERROR(b.ray_staging.Reserve(total_bytes, stream_));
  uint8_t* device = b.ray_out.get();
  RaycastDeviceOutput out;
  out.depth = reinterpret_cast<float*>(device);
  out.color = ro.compute_color ? reinterpret_cast<Rgb8*>(device + depth_bytes) : nullptr;
  out.normals_world = ro.compute_normals ? reinterpret_cast<float*>(device + normals_offset) : nullptr;
  TANDEM_RETURN_IF_ERROR(Raycast(camera, T_world_cam, ro, out));
  const uint8_t* host = b.ray_staging.as<uint8_t>();
  TANDEM_CUDA_RETURN_IF_ERROR(
      cudaMemcpyAsync(b.ray_staging.as<uint8_t>(), device, total_bytes, cudaMemcpyDeviceToHost, stream_));
  // The result images are allocated (first touch of fresh pages) while the
  // GPU works; then one synchronisation and one copy per image.
  RaycastResult result;
  result.depth = DepthMap(camera.width, camera.height);
  if (ro.compute_color) result.color = ImageRgb(camera.width, camera.height);
  if (ro.compute_normals) result.normals_world = Image<Vec3f>(camera.width, camera.height, Vec3f::Zero());
  TANDEM_RETURN_IF_ERROR(Sync(stream_));
  std::memcpy(result.depth.data(), host, depth_bytes);
  if (ro.compute_color) std::memcpy(static_cast<void*>(result.color.data()), host + depth_bytes, color_bytes);
  if (ro.compute_normals) std::memcpy(result.normals_world.data()->data(), host + normals_offset, normal_bytes);
  return result;
}

Status CudaTsdfMap::MeshDirtyBlocks(size_t* num_dirty_out, const int32_t** items_out,
                                    std::shared_ptr<const internal::MeshChunk>* chunk_out) {
  Buffers& b = *buffers_;
  *num_dirty_out = 0;
  *items_out = nullptr;
  chunk_out->reset();
  const size_t num_slots = size_t(slots_used_);
  if (num_slots == 0) return Status::Ok();
  TANDEM_RETURN_IF_ERROR(UploadSlotKeys());
  // The host's flags (evictions, FromCpu) join the integrate kernel's on the
  // device; they stay set on the host until meshing succeeds.
  const uint8_t* host_dirty = nullptr;
  if (host_dirty_pending_) {
    TANDEM_RETURN_IF_ERROR(Reserve(&b.host_dirty, num_slots, stream_));
    TANDEM_ASSIGN_OR_RETURN(char* staged, b.host_dirty_upload.Acquire(num_slots, stream_));
    std::memcpy(staged, slot_mesh_dirty_.data(), num_slots);
    TANDEM_CUDA_RETURN_IF_ERROR(
        cudaMemcpyAsync(b.host_dirty.get(), staged, num_slots, cudaMemcpyHostToDevice, stream_));
    TANDEM_RETURN_IF_ERROR(b.host_dirty_upload.Queued(stream_));
    host_dirty = b.host_dirty.get();
  }
  // All sizing first (growth synchronises), then the kernels back to back.
  const size_t meta_ints = kMeshMetaInts + kMeshItemInts * num_slots;
  TANDEM_RETURN_IF_ERROR(Reserve(&b.mesh_meta, meta_ints, stream_));
  TANDEM_RETURN_IF_ERROR(Reserve(&b.mesh_blocks, 3 * num_slots, stream_));
  TANDEM_RETURN_IF_ERROR(b.mesh_meta_staging.Reserve(meta_ints * sizeof(int32_t), stream_));
  // Output sized from the last call's totals; the kernel reports the real
  // ones, and runs again into larger buffers when they do not fit.
  const size_t vertex_guess = std::max<size_t>(last_mesh_vertices_ + last_mesh_vertices_ / 4, 1 << 14);
  const size_t triangle_guess = std::max<size_t>(last_mesh_triangles_ + last_mesh_triangles_ / 4, 1 << 14);
  TANDEM_RETURN_IF_ERROR(Reserve(&b.mesh_vertices, 3 * vertex_guess, stream_));
  TANDEM_RETURN_IF_ERROR(Reserve(&b.mesh_colors, 3 * vertex_guess, stream_));
  TANDEM_RETURN_IF_ERROR(Reserve(&b.mesh_triangles, 3 * triangle_guess, stream_));
  int32_t* meta = b.mesh_meta.get();
  int32_t* meta_host = b.mesh_meta_staging.as<int32_t>();

  TANDEM_CUDA_RETURN_IF_ERROR(cudaMemsetAsync(meta, 0, kMeshMetaInts * sizeof(int32_t), stream_));
  TANDEM_RETURN_IF_ERROR(TimerBegin(Stage::kMesh));
  ci::DirtyListParams lp;
  lp.slot_keys = b.slot_keys.get();
  lp.num_slots = int(num_slots);
  lp.device_dirty = b.slot_dirty.get();
  lp.host_dirty = host_dirty;
  lp.count = meta;
  lp.items = meta + kMeshMetaInts;
  lp.item_stride = int(kMeshItemInts);
  lp.blocks = b.mesh_blocks.get();
  TANDEM_CUDA_RETURN_IF_ERROR(ci::ListDirtyBlocks(lp, stream_));
  ci::MeshParams p;
  p.table = b.Table();
  p.pool = reinterpret_cast<const ci::GpuVoxel*>(b.pool.get());
  p.blocks = b.mesh_blocks.get();
  p.num_blocks = int(num_slots);  // at most; the kernel reads the listed count
  p.num_blocks_device = meta;
  p.voxel_size = options_.voxel_size_m;
  p.counters = meta + 1;
  p.records = meta + kMeshMetaInts + 1;  // after each item's slot
  p.record_stride = int(kMeshItemInts);
  auto set_outputs = [&] {
    p.vertices = b.mesh_vertices.get();
    p.colors = b.mesh_colors.get();
    p.triangles = b.mesh_triangles.get();
    p.vertex_capacity = int(std::min<size_t>(b.mesh_vertices.size() / 3, b.mesh_colors.size() / 3));
    p.triangle_capacity = int(b.mesh_triangles.size() / 3);
  };
  set_outputs();
  TANDEM_CUDA_RETURN_IF_ERROR(ci::MeshBlocks(p, stream_));
  TANDEM_RETURN_IF_ERROR(TimerEnd(Stage::kMesh));
  // One read-back: the counts and the items of as many blocks as a few
  // calls like the last ones list (the rest, if any, in a second copy).
  const size_t guess = std::min(num_slots, std::max<size_t>(4096, 2 * last_dirty_));
  TANDEM_RETURN_IF_ERROR(Download(meta, kMeshMetaInts + kMeshItemInts * guess, meta_host, stream_));
  const int32_t listed = meta_host[0];
  if (listed < 0 || size_t(listed) > num_slots || meta_host[1] < 0 || meta_host[2] < 0) {
    return Internal("CUDA TSDF meshing: bad counts read back (" + std::to_string(listed) + " blocks listed of " +
                    std::to_string(num_slots) + " slots)");
  }
  const size_t num_dirty = size_t(listed);
  if (num_dirty > guess) {
    TANDEM_RETURN_IF_ERROR(Download(meta + kMeshMetaInts + kMeshItemInts * guess, kMeshItemInts * (num_dirty - guess),
                                    meta_host + kMeshMetaInts + kMeshItemInts * guess, stream_));
  }
  // The list is on the host and its device flags are cleared: from here on
  // a failure flags the listed blocks on the host, to be meshed next time.
  const int32_t* items = meta_host + kMeshMetaInts;
  auto fail = [&](Status st) {
    for (size_t i = 0; i < num_dirty; ++i) slot_mesh_dirty_[size_t(items[kMeshItemInts * i])] = 1;
    if (num_dirty > 0) host_dirty_pending_ = true;
    return st;
  };
  size_t nv = size_t(meta_host[1]), nt = size_t(meta_host[2]);
  if (nv > size_t(p.vertex_capacity) || nt > size_t(p.triangle_capacity)) {
    // The list stays on the device: mesh it again into larger buffers.
    Status st = Reserve(&b.mesh_vertices, 3 * nv, stream_);
    if (st.ok()) st = Reserve(&b.mesh_colors, 3 * nv, stream_);
    if (st.ok()) st = Reserve(&b.mesh_triangles, 3 * nt, stream_);
    if (st.ok()) st = CheckCuda(cudaMemsetAsync(meta + 1, 0, 2 * sizeof(int32_t), stream_), "cudaMemsetAsync");
    if (st.ok()) st = TimerBegin(Stage::kMesh);
    set_outputs();
    if (st.ok()) st = CheckCuda(ci::MeshBlocks(p, stream_), "mesh kernel launch");
    if (st.ok()) st = TimerEnd(Stage::kMesh);
    if (st.ok()) st = Download(meta, kMeshMetaInts + kMeshItemInts * num_dirty, meta_host, stream_);
    if (!st.ok()) return fail(st);
    if (size_t(meta_host[1]) != nv || size_t(meta_host[2]) != nt || size_t(meta_host[0]) != num_dirty) {
      return fail(Internal("CUDA TSDF meshing: output totals changed between two runs"));
    }
  }
  if (num_dirty > 0) {  // a call with nothing to do says nothing about the next keyframe's
    last_dirty_ = num_dirty;
    last_mesh_vertices_ = nv;
    last_mesh_triangles_ = nt;
  }
  *num_dirty_out = num_dirty;
  *items_out = items;
  if (nt == 0) return Status::Ok();  // no surface anywhere: no chunk
  // The compacted vertices / colours / triangles of all blocks go into one
  // page-locked chunk (from the map's pool); the store's block meshes
  // become views into it. The copies are queued, not waited for: the
  // caller builds the views meanwhile and synchronises before returning.
  const size_t vertex_bytes = Align16(3 * nv * sizeof(float)), color_bytes = Align16(3 * nv);
  const size_t triangle_bytes = 3 * nt * sizeof(int32_t);
  auto chunk = std::make_shared<PinnedMeshChunk>();
  chunk->pool = b.mesh_pool;
  chunk->used_bytes = vertex_bytes + color_bytes + triangle_bytes;
  Status st = b.mesh_pool->Take(std::max<size_t>(chunk->used_bytes, 16), &chunk->ptr, &chunk->capacity);
  if (!st.ok()) return fail(st);
  char* base = static_cast<char*>(chunk->ptr);
  chunk->vertices = reinterpret_cast<const float*>(base);
  chunk->colors = reinterpret_cast<const uint8_t*>(base + vertex_bytes);
  chunk->triangles = reinterpret_cast<const int32_t*>(base + vertex_bytes + color_bytes);
  auto copy = [&](const void* device, const void* host, size_t bytes) {
    if (bytes == 0) return Status::Ok();
    return CheckCuda(cudaMemcpyAsync(const_cast<void*>(host), device, bytes, cudaMemcpyDeviceToHost, stream_),
                     "cudaMemcpyAsync(mesh to host)");
  };
  st = copy(b.mesh_vertices.get(), chunk->vertices, 3 * nv * sizeof(float));
  if (st.ok()) st = copy(b.mesh_colors.get(), chunk->colors, 3 * nv);
  if (st.ok()) st = copy(b.mesh_triangles.get(), chunk->triangles, triangle_bytes);
  if (!st.ok()) {
    cudaStreamSynchronize(stream_);  // no copy may still target the chunk when it goes back to the pool
    return fail(st);
  }
  *chunk_out = chunk;
  return Status::Ok();
}

void CudaTsdfMap::CompactMeshChunks() {
  // A chunk whose views are mostly gone (re-meshed blocks) still holds all
  // its memory. When such chunks together hold at least as much as the
  // newest chunk, their remaining views are copied into owned meshes (one
  // pass over the store), which frees them. Copies stay within a quarter of
  // what was emitted; held memory within about 4x the live views.
  Buffers& b = *buffers_;
  std::vector<const internal::MeshChunk*> sparse;
  size_t sparse_bytes = 0, newest_bytes = 0;
  std::vector<std::weak_ptr<const PinnedMeshChunk>> alive;
  for (const auto& w : b.mesh_chunks) {
    std::shared_ptr<const PinnedMeshChunk> c = w.lock();
    if (!c) continue;
    alive.push_back(w);
    newest_bytes = c->used_bytes;
    const size_t views = size_t(c.use_count()) - 1;  // less the one held here
    if (4 * views < c->num_views) {
      sparse.push_back(c.get());
      sparse_bytes += c->used_bytes;
    }
  }
  b.mesh_chunks.swap(alive);
  if (sparse.empty() || sparse_bytes < newest_bytes) return;
  std::sort(sparse.begin(), sparse.end());
  for (auto& kv : meshes_) {
    internal::StoredMesh& m = kv.second;
    if (!m.chunk || !std::binary_search(sparse.begin(), sparse.end(), m.chunk.get())) continue;
    TriangleMesh owned = m.Materialize();
    const uint64_t version = m.version;
    m.Clear();
    m.version = version;
    m.mesh = std::move(owned);
  }
}

StatusOr<size_t> CudaTsdfMap::TryUpdateMesh() {
  TANDEM_DEVICE_SCOPE(config_.device);
  Buffers& b = *buffers_;
  TimerStart(Stage::kMesh);
  // Live dirty blocks, listed on the device (the integrate kernel's flags
  // and the host's), meshed there, their counts and records read back;
  // their vertices, colours and triangles are still copying on return.
  size_t num_dirty = 0;
  const int32_t* items = nullptr;  // kMeshItemInts per block: slot, first vertex, vertices, first triangle, triangles
  std::shared_ptr<const internal::MeshChunk> chunk;
  TANDEM_RETURN_IF_ERROR(MeshDirtyBlocks(&num_dirty, &items, &chunk));
  host_dirty_pending_ = false;  // every live flagged slot is listed
  // The store's "removed, pending" entries (the CPU map finds them by a
  // scan; here RemoveBlock lists them; a block removed twice is listed
  // twice, hence the dedup).
  std::vector<BlockIndex> removed;
  removed.reserve(removed_pending_.size());
  for (const BlockIndex& bi : removed_pending_) {
    auto it = meshes_.find(bi);
    if (it != meshes_.end() && it->second.version == UINT64_MAX) removed.push_back(bi);
  }
  std::sort(removed.begin(), removed.end());
  removed.erase(std::unique(removed.begin(), removed.end()), removed.end());
  if (num_dirty == 0 && removed.empty()) {
    removed_pending_.clear();
    return size_t(0);
  }
  ++generation_;
  for (const BlockIndex& bi : removed) {
    internal::StoredMesh& m = meshes_[bi];
    m.Clear();
    m.version = generation_;
  }
  removed_pending_.clear();
  // One pass over the listed blocks, while the chunk copies. Store entries
  // come from the slot's cached pointer (a hash look-up only the first time
  // a slot's block is meshed), prefetched a few blocks ahead.
  constexpr size_t kPrefetchAhead = 8;
  internal::StoredMesh* const none = NoStoredMesh();
  size_t views = 0;
  for (size_t i = 0; i < num_dirty; ++i) {
    if (i + kPrefetchAhead < num_dirty) {
      const internal::StoredMesh* ahead = slot_meshes_[size_t(items[kMeshItemInts * (i + kPrefetchAhead)])];
      if (ahead && ahead != none) {
        __builtin_prefetch(ahead, 1);
        __builtin_prefetch(reinterpret_cast<const char*>(ahead) + 64, 1);
      }
    }
    const int32_t* r = items + kMeshItemInts * i;  // slot, first vertex, vertices, first triangle, triangles
    const size_t slot = size_t(r[0]);
    slot_mesh_dirty_[slot] = 0;
    const bool has_surface = r[4] > 0;  // records of blocks without cubes are all zero
    internal::StoredMesh*& entry = slot_meshes_[slot];
    if (!entry) {
      auto it = meshes_.find(UnpackBlock(slot_keys_[slot]));
      entry = it == meshes_.end() ? none : &it->second;
    }
    // A block that never had a surface and still has none is not news.
    if (!has_surface && (entry == none || entry->empty())) continue;
    if (entry == none) entry = &meshes_[UnpackBlock(slot_keys_[slot])];
    internal::StoredMesh& m = *entry;
    m.Clear();
    m.version = generation_;
    if (!has_surface) continue;
    m.chunk = chunk;
    m.first_vertex = uint32_t(r[1]);
    m.num_vertices = uint32_t(r[2]);
    m.first_triangle = uint32_t(r[3]);
    m.num_triangles = uint32_t(r[4]);
    ++views;
  }
  if (chunk && views > 0) {
    auto pinned = std::static_pointer_cast<const PinnedMeshChunk>(chunk);
    pinned->num_views = views;
    b.mesh_chunks.push_back(pinned);
  }
  // Older chunks only (their data landed in earlier calls), so this too
  // overlaps the copies.
  CompactMeshChunks();
  // The chunk's vertices, colours and triangles have landed; until here
  // only the counts and records were read.
  const Status copied = Sync(stream_);
  if (!copied.ok()) {
    // The views are there but their data may not be: drop them, and mesh
    // these blocks again next time.
    for (size_t i = 0; i < num_dirty; ++i) {
      const size_t slot = size_t(items[kMeshItemInts * i]);
      internal::StoredMesh* entry = slot_meshes_[slot];
      if (chunk && entry && entry != none && entry->chunk == chunk) entry->Clear();
      slot_mesh_dirty_[slot] = 1;
    }
    host_dirty_pending_ = num_dirty > 0;
    return copied;
  }
  return num_dirty + removed.size();
}

size_t CudaTsdfMap::UpdateMesh() {
  StatusOr<size_t> n = TryUpdateMesh();
  if (!n.ok()) {
    last_error_ = n.status();
    return 0;
  }
  return *n;
}

MeshDelta CudaTsdfMap::MeshChangesSince(uint64_t since) const {
  return internal::MeshStoreChangesSince(meshes_, generation_, since);
}

TriangleMesh CudaTsdfMap::ExtractMesh() const { return internal::MeshStoreExtract(meshes_); }

StatusOr<std::unique_ptr<TsdfMap>> CudaTsdfMap::ToCpu() const {
  TANDEM_DEVICE_SCOPE(config_.device);
  std::vector<Voxel> pool(size_t(slots_used_) * kVoxelsPerBlock);
  TANDEM_RETURN_IF_ERROR(Download(buffers_->pool.get(), pool.size(), pool.data(), stream_));
  TANDEM_ASSIGN_OR_RETURN(std::unique_ptr<TsdfMap> map, TsdfMap::Create(options_));
  // As TsdfMap::Load fills a map: blocks in index order, all to be meshed.
  for (const BlockIndex& bi : BlockIndices()) {
    Voxel* voxels = map->AddBlockForFill(bi);
    if (!voxels) return Internal("CUDA TSDF ToCpu: block listed twice");
    std::memcpy(voxels, pool.data() + size_t(blocks_.at(PackBlock(bi)).slot) * kVoxelsPerBlock,
                kVoxelsPerBlock * sizeof(Voxel));
  }
  return map;
}

StatusOr<std::unique_ptr<CudaTsdfMap>> CudaTsdfMap::FromCpu(const TsdfMap& cpu, const CudaTsdfConfig& config) {
  TANDEM_ASSIGN_OR_RETURN(std::unique_ptr<CudaTsdfMap> map, Create(cpu.options(), config));
  TANDEM_DEVICE_SCOPE(config.device);
  const std::vector<BlockIndex> indices = cpu.BlockIndices();
  const size_t n = indices.size();
  if (config.max_block_capacity > 0 && n > size_t(config.max_block_capacity)) {
    return ResourceExhausted("CUDA TSDF pool full: the map has " + std::to_string(n) +
                             " blocks, cuda tsdf max_block_capacity is " + std::to_string(config.max_block_capacity));
  }
  int hash_capacity = config.hash_capacity;
  while (n * 2 > size_t(hash_capacity) && hash_capacity < config.max_hash_capacity) hash_capacity *= 2;
  if (n * 8 > size_t(hash_capacity) * 7) {
    return ResourceExhausted("CUDA TSDF hash table full: " + std::to_string(n) +
                             " blocks do not fit cuda tsdf max_hash_capacity " + std::to_string(config.max_hash_capacity));
  }
  TANDEM_RETURN_IF_ERROR(map->EnsurePoolCapacity(int(n)));
  std::vector<Voxel> voxels(n * kVoxelsPerBlock);
  for (size_t i = 0; i < n; ++i) {
    std::memcpy(voxels.data() + i * kVoxelsPerBlock, cpu.FindBlock(indices[i]), kVoxelsPerBlock * sizeof(Voxel));
    map->blocks_[PackBlock(indices[i])] = BlockInfo{int(i)};
    map->slot_keys_.push_back(PackBlock(indices[i]));
    map->slot_mesh_dirty_.push_back(1);  // meshed at the next UpdateMesh, as after TsdfMap::Load
  }
  map->slot_meshes_.assign(n, nullptr);
  map->slots_used_ = int(n);
  map->slot_keys_stale_lo_ = 0;
  map->slot_keys_stale_hi_ = n;
  map->host_dirty_pending_ = n > 0;
  if (n > 0) {
    TANDEM_RETURN_IF_ERROR(map->buffers_->pool.CopyFromHost(voxels.data(), voxels.size(), map->stream_));
  }
  TANDEM_RETURN_IF_ERROR(map->RebuildHashTable(hash_capacity));
  TANDEM_RETURN_IF_ERROR(Sync(map->stream_));
  return map;
}

}  // namespace tandem::tsdf
