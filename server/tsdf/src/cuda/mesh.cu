// Marching cubes per block, reproducing TsdfMap::MeshBlock exactly: the same
// case table (uploaded to constant memory), the same vertices (one per
// crossing edge, from global voxel coordinates) and the same vertex order.
//
// The CPU numbers a vertex when a cube first uses it, walking cubes in
// linear order and each cube's triangle corners in order. Here every corner
// of every triangle gets a "use" number u = 3 * (triangle index) + corner,
// triangle indices come from a block-wide scan over cubes, and a vertex's id
// is the number of edges whose first use (atomicMin of u) comes before its
// own: a second scan over cubes of "first uses per cube". So the GPU block
// mesh is identical to the CPU's, vertex order included.
#include <mutex>

#include "device_common.cuh"

namespace tandem::tsdf::cuda_internal {
namespace {

constexpr int kMaxCaseTriangles = 12;  // CubeCase::edges capacity
constexpr int kEdgeSide = kBlockSide + 1;
constexpr int kEdgeSlots = kEdgeSide * kEdgeSide * kEdgeSide * 3;
constexpr int kWarps = kBlockVoxels / 32;

__constant__ uint8_t c_num_triangles[256];
__constant__ uint8_t c_edges[256 * kMaxCaseTriangles * 3];
__constant__ int c_edge_corners[12 * 2];

// Exclusive prefix sum over the 512 threads of a block (linear thread id
// order); *total gets the sum. All threads must call it.
__device__ int BlockExclusiveScan(int value, int* total) {
  __shared__ int warp_sums[kWarps];
  __shared__ int warp_prefix[kWarps];
  const int tid = threadIdx.x + blockDim.x * (threadIdx.y + blockDim.y * threadIdx.z);
  const int lane = tid & 31, warp = tid >> 5;
  int inclusive = value;
  for (int offset = 1; offset < 32; offset <<= 1) {
    const int n = __shfl_up_sync(0xffffffffu, inclusive, offset);
    if (lane >= offset) inclusive += n;
  }
  if (lane == 31) warp_sums[warp] = inclusive;
  __syncthreads();
  if (warp == 0) {
    int s = lane < kWarps ? warp_sums[lane] : 0;
    for (int offset = 1; offset < 32; offset <<= 1) {
      const int n = __shfl_up_sync(0xffffffffu, s, offset);
      if (lane >= offset) s += n;
    }
    if (lane < kWarps) warp_prefix[lane] = s;  // inclusive over warps
  }
  __syncthreads();
  const int result = (warp > 0 ? warp_prefix[warp - 1] : 0) + inclusive - value;
  *total = warp_prefix[kWarps - 1];
  __syncthreads();  // the arrays are reused by the next call
  return result;
}

__device__ __forceinline__ int EdgeSlot(int x, int y, int z, int edge) {
  const int a = c_edge_corners[2 * edge];
  const int sx = x + (a & 1), sy = y + ((a >> 1) & 1), sz = z + ((a >> 2) & 1);
  return ((sz * kEdgeSide + sy) * kEdgeSide + sx) * 3 + edge / 4;
}

__device__ __forceinline__ uint8_t MixByte(uint8_t u, uint8_t w, float alpha) {
  return uint8_t(RoundHalfAway(float(u) + alpha * (float(w) - float(u))));
}

__global__ void __launch_bounds__(kBlockVoxels) MeshKernel(MeshParams p) {
  __shared__ int neighbour_slot[8];
  __shared__ int first_use[kEdgeSlots];
  __shared__ int vertex_id[kEdgeSlots];
  __shared__ int vertex_base, triangle_base;
  __shared__ bool write_ok;

  const int item = blockIdx.x;  // grid = num_blocks
  if (p.num_blocks_device && item >= *p.num_blocks_device) return;  // uniform across the block
  int* const record = p.records + size_t(p.record_stride) * item;
  const int bx = p.blocks[3 * item], by = p.blocks[3 * item + 1], bz = p.blocks[3 * item + 2];
  const int x = threadIdx.x, y = threadIdx.y, z = threadIdx.z;
  const int tid = x + kBlockSide * (y + kBlockSide * z);  // the CPU's cube order
  if (tid < 8) neighbour_slot[tid] = FindSlot(p.table, PackBlock(bx + (tid & 1), by + ((tid >> 1) & 1), bz + ((tid >> 2) & 1)));
  for (int i = tid; i < kEdgeSlots; i += kBlockVoxels) first_use[i] = 0x7fffffff;
  __syncthreads();
  if (neighbour_slot[0] < 0) {  // uniform across the block
    if (tid == 0) {
      for (int k = 0; k < 4; ++k) record[k] = 0;
    }
    return;
  }

  // This thread's cube: corners from this block and its +x/+y/+z neighbours.
  GpuVoxel corner[8];
  bool ok = true;
  int mask = 0;
  for (int k = 0; k < 8; ++k) {
    const int cx = x + (k & 1), cy = y + ((k >> 1) & 1), cz = z + ((k >> 2) & 1);
    const int nb = (cx >= kBlockSide) | ((cy >= kBlockSide) << 1) | ((cz >= kBlockSide) << 2);
    const int slot = neighbour_slot[nb];
    if (slot < 0) {
      ok = false;
      corner[k] = GpuVoxel{0.0f, 0.0f, 0, 0, 0, 0};
      continue;
    }
    const int lx = cx & (kBlockSide - 1), ly = cy & (kBlockSide - 1), lz = cz & (kBlockSide - 1);
    corner[k] = p.pool[size_t(slot) * kBlockVoxels + (lx + kBlockSide * (ly + kBlockSide * lz))];
    if (!(corner[k].weight > 0)) ok = false;
    if (corner[k].sdf < 0) mask |= 1 << k;
  }
  const int num_tris = (ok && mask != 0 && mask != 255) ? int(c_num_triangles[mask]) : 0;
  const uint8_t* edges = c_edges + mask * kMaxCaseTriangles * 3;

  int total_triangles = 0;
  const int tri_offset = BlockExclusiveScan(num_tris, &total_triangles);
  for (int t = 0; t < num_tris; ++t) {
    for (int j = 0; j < 3; ++j) atomicMin(&first_use[EdgeSlot(x, y, z, edges[3 * t + j])], 3 * (tri_offset + t) + j);
  }
  __syncthreads();
  int num_first = 0;
  for (int t = 0; t < num_tris; ++t) {
    for (int j = 0; j < 3; ++j) num_first += first_use[EdgeSlot(x, y, z, edges[3 * t + j])] == 3 * (tri_offset + t) + j;
  }
  int total_vertices = 0;
  const int vertex_offset = BlockExclusiveScan(num_first, &total_vertices);
  if (tid == 0) {
    const int vb = atomicAdd(&p.counters[0], total_vertices);
    const int tb = atomicAdd(&p.counters[1], total_triangles);
    vertex_base = vb;
    triangle_base = tb;
    write_ok = vb + total_vertices <= p.vertex_capacity && tb + total_triangles <= p.triangle_capacity;
    record[0] = vb;
    record[1] = total_vertices;
    record[2] = tb;
    record[3] = total_triangles;
  }
  __syncthreads();

  const float vs = p.voxel_size;
  const int gx0 = bx * kBlockSide, gy0 = by * kBlockSide, gz0 = bz * kBlockSide;
  int next = vertex_offset;
  for (int t = 0; t < num_tris; ++t) {
    for (int j = 0; j < 3; ++j) {
      const int e = edges[3 * t + j];
      const int slot = EdgeSlot(x, y, z, e);
      if (first_use[slot] != 3 * (tri_offset + t) + j) continue;
      const int id = next++;
      vertex_id[slot] = id;
      if (!write_ok) continue;
      const int a = c_edge_corners[2 * e], b = c_edge_corners[2 * e + 1];
      const int sx = x + (a & 1), sy = y + ((a >> 1) & 1), sz = z + ((a >> 2) & 1);
      const float sa = corner[a].sdf, sb = corner[b].sdf;
      const float alpha = sa / (sa - sb);
      float pos[3] = {(float(gx0 + sx) + 0.5f) * vs, (float(gy0 + sy) + 0.5f) * vs, (float(gz0 + sz) + 0.5f) * vs};
      pos[e / 4] += alpha * vs;
      const size_t v = size_t(vertex_base) + id;
      p.vertices[3 * v] = pos[0];
      p.vertices[3 * v + 1] = pos[1];
      p.vertices[3 * v + 2] = pos[2];
      p.colors[3 * v] = MixByte(corner[a].r, corner[b].r, alpha);
      p.colors[3 * v + 1] = MixByte(corner[a].g, corner[b].g, alpha);
      p.colors[3 * v + 2] = MixByte(corner[a].b, corner[b].b, alpha);
    }
  }
  __syncthreads();
  if (!write_ok) return;
  for (int t = 0; t < num_tris; ++t) {
    const size_t tri = size_t(triangle_base) + tri_offset + t;
    for (int j = 0; j < 3; ++j) p.triangles[3 * tri + j] = vertex_id[EdgeSlot(x, y, z, edges[3 * t + j])];
  }
}

constexpr int kListThreads = 256;

__global__ void __launch_bounds__(kListThreads) ListDirtyKernel(DirtyListParams p) {
  const int s = blockIdx.x * blockDim.x + threadIdx.x;
  bool want = false;
  uint64_t key = kEmptyKey;
  if (s < p.num_slots) {
    const uint8_t device_flag = p.device_dirty[s];
    if (device_flag) p.device_dirty[s] = 0;
    key = p.slot_keys[s];
    want = (device_flag || (p.host_dirty && p.host_dirty[s])) && key != kEmptyKey;
  }
  // One atomic per warp (every lane takes part: no early return above).
  const unsigned lanes = __ballot_sync(0xffffffffu, want);
  if (lanes == 0) return;
  const int lane = int(threadIdx.x & 31);
  const int leader = __ffs(lanes) - 1;
  int base = 0;
  if (lane == leader) base = atomicAdd(p.count, __popc(lanes));
  base = __shfl_sync(0xffffffffu, base, leader);
  if (!want) return;
  const int i = base + __popc(lanes & ((1u << lane) - 1u));
  p.items[size_t(p.item_stride) * i] = s;
  int x, y, z;
  UnpackBlock(key, &x, &y, &z);
  p.blocks[3 * size_t(i)] = x;
  p.blocks[3 * size_t(i) + 1] = y;
  p.blocks[3 * size_t(i) + 2] = z;
}

}  // namespace

cudaError_t ListDirtyBlocks(const DirtyListParams& p, cudaStream_t stream) {
  if (p.num_slots <= 0) return cudaSuccess;
  ListDirtyKernel<<<(p.num_slots + kListThreads - 1) / kListThreads, kListThreads, 0, stream>>>(p);
  return cudaGetLastError();
}

cudaError_t UploadCubeCases(const uint8_t* num_triangles, const uint8_t* edges, const int* edge_corners,
                            cudaStream_t stream) {
  static std::mutex mutex;
  static uint64_t uploaded = 0;  // bit per device
  int device = 0;
  cudaError_t err = cudaGetDevice(&device);
  if (err != cudaSuccess) return err;
  std::lock_guard<std::mutex> lock(mutex);
  if (device < 64 && (uploaded >> device) & 1) return cudaSuccess;
  err = cudaMemcpyToSymbolAsync(c_num_triangles, num_triangles, 256, 0, cudaMemcpyHostToDevice, stream);
  if (err == cudaSuccess) {
    err = cudaMemcpyToSymbolAsync(c_edges, edges, 256 * kMaxCaseTriangles * 3, 0, cudaMemcpyHostToDevice, stream);
  }
  if (err == cudaSuccess) {
    err = cudaMemcpyToSymbolAsync(c_edge_corners, edge_corners, sizeof(int) * 24, 0, cudaMemcpyHostToDevice, stream);
  }
  // Other maps' streams may use the table as soon as the flag is set.
  if (err == cudaSuccess) err = cudaStreamSynchronize(stream);
  if (err == cudaSuccess && device < 64) uploaded |= uint64_t(1) << device;
  return err;
}

cudaError_t MeshBlocks(const MeshParams& p, cudaStream_t stream) {
  if (p.num_blocks <= 0) return cudaSuccess;
  MeshKernel<<<p.num_blocks, dim3(kBlockSide, kBlockSide, kBlockSide), 0, stream>>>(p);
  return cudaGetLastError();
}

}  // namespace tandem::tsdf::cuda_internal
