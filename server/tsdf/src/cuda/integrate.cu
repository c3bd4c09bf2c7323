// Integration kernels: touched-block collection, slot reset, voxel update.
// Each mirrors the per-block voxel update of TsdfMap::Integrate (src/integrate_block.h).
#include "device_common.cuh"

namespace tandem::tsdf::cuda_internal {
namespace {

// Adds key to the frame's set; the thread that claims an empty entry also
// appends the key to the list, so the list holds each key once.
__device__ void InsertTouched(const CollectParams& p, uint64_t key) {
  uint32_t h = MixKey(key) & p.set.mask;
  for (uint32_t probe = 0; probe <= p.set.mask; ++probe) {
    const uint64_t k = p.set.keys[h];
    if (k == key) return;
    if (k == kEmptyKey) {
      const unsigned long long prev = atomicCAS(reinterpret_cast<unsigned long long*>(p.set.keys + h),
                                                static_cast<unsigned long long>(kEmptyKey),
                                                static_cast<unsigned long long>(key));
      if (prev == kEmptyKey) {
        const int at = atomicAdd(&p.counters[0], 1);
        if (at >= p.list_capacity) {
          atomicExch(&p.counters[1], 1);
          return;
        }
        p.list[at] = key;
        // Existing blocks become integrate work items here, so that only
        // the new keys travel to the host.
        const int32_t slot = FindSlot(p.table, key);
        if (slot >= 0) {
          const int w = atomicAdd(&p.counters[5], 1);  // < counters[0] <= list_capacity
          constexpr uint64_t kMask = (uint64_t(1) << 21) - 1;
          p.work[4 * w] = slot;
          p.work[4 * w + 1] = int(int64_t((key >> 42) & kMask) - kPackOffset);
          p.work[4 * w + 2] = int(int64_t((key >> 21) & kMask) - kPackOffset);
          p.work[4 * w + 3] = int(int64_t(key & kMask) - kPackOffset);
        } else {
          p.fresh[atomicAdd(&p.counters[6], 1)] = key;  // likewise in range
        }
        return;
      }
      if (prev == key) return;
    }
    h = (h + 1) & p.set.mask;
  }
  atomicExch(&p.counters[1], 1);  // the set is full: the host grows it and runs again
}

__global__ void CollectKernel(CollectParams p) {
  const int x = blockIdx.x * blockDim.x + threadIdx.x;
  const int y = blockIdx.y * blockDim.y + threadIdx.y;
  if (x >= p.camera.width || y >= p.camera.height) return;
  const float d = p.depth[size_t(y) * p.camera.width + x];
  if (!ValidDepth(d) || d < p.min_depth || d > p.max_depth) return;
  const float* R = p.T_world_cam.R;
  const float* t = p.T_world_cam.t;
  const Float3 ray = MatVec(R, (float(x) - p.camera.cx) / p.camera.fx, (float(y) - p.camera.cy) / p.camera.fy, 1.0f);
  const float trunc = p.truncation, bs = p.block_size;
  uint64_t last = kEmptyKey;
  for (int s = 0; s < p.samples; ++s) {
    const float z = StdMax(p.min_depth, d - trunc + 2.0f * trunc * float(s) / float(p.samples - 1));
    const float px = t[0] + ray.x * z, py = t[1] + ray.y * z, pz = t[2] + ray.z * z;
    const uint64_t key = PackBlock(int(floorf(px / bs)), int(floorf(py / bs)), int(floorf(pz / bs)));
    if (key != last) {
      InsertTouched(p, key);
      last = key;
    }
  }
}

__global__ void ResetKernel(GpuVoxel* pool, uint8_t* slot_dirty, const int32_t* slots, int n) {
  const int i = blockIdx.x;
  if (i >= n) return;
  if (threadIdx.x == 0) slot_dirty[slots[i]] = 0;
  GpuVoxel* v = pool + size_t(slots[i]) * kBlockVoxels;
  for (int k = threadIdx.x; k < kBlockVoxels; k += blockDim.x) v[k] = GpuVoxel{0.0f, 0.0f, 0, 0, 0, 0};
}

__global__ void __launch_bounds__(kBlockVoxels) IntegrateKernel(IntegrateParams p) {
  const int item = blockIdx.x;  // grid = num_work, so always in range
  const int slot = p.work[4 * item];
  const int bx = p.work[4 * item + 1], by = p.work[4 * item + 2], bz = p.work[4 * item + 3];
  const int x = threadIdx.x, y = threadIdx.y, z = threadIdx.z;
  const float vs = p.voxel_size, bs = p.block_size;
  const float* R = p.T_cam_world.R;
  const float* t = p.T_cam_world.t;
  // As the CPU: the row start is transformed, then the x step added x times.
  const float ox = float(bx) * bs + 0.5f * vs, oy = float(by) * bs + 0.5f * vs, oz = float(bz) * bs + 0.5f * vs;
  const float rx = ox + 0.0f, ry = oy + float(y) * vs, rz = oz + float(z) * vs;
  Float3 pc = MatVec(R, rx, ry, rz);
  pc = {pc.x + t[0], pc.y + t[1], pc.z + t[2]};
  const float sx = R[0] * vs, sy = R[3] * vs, sz = R[6] * vs;  // R_cw.col(0) * vs
  for (int i = 0; i < x; ++i) pc = {pc.x + sx, pc.y + sy, pc.z + sz};

  bool changed = false;
  if (pc.z >= p.min_depth) {
    const float inv_z = 1.0f / pc.z;
    const float uf = p.camera.fx * pc.x * inv_z + p.camera.cx;
    const float vf = p.camera.fy * pc.y * inv_z + p.camera.cy;
    // The range test only guards the int conversion (the CPU's lround is
    // undefined there too); in-image pixels are far inside it.
    if (fabsf(uf) < 1e9f && fabsf(vf) < 1e9f) {
      const int u = RoundHalfAway(uf), v = RoundHalfAway(vf);
      if (u >= 0 && v >= 0 && u < p.camera.width && v < p.camera.height) {
        const size_t pixel = size_t(v) * p.camera.width + u;
        const float d = p.depth[pixel];
        if (ValidDepth(d) && d >= p.min_depth && d <= p.max_depth) {
          const float sdf = d - pc.z;
          if (!(sdf < -p.truncation)) {
            const float tsdf = StdMin(sdf, p.truncation);
            GpuVoxel* vox = p.pool + size_t(slot) * kBlockVoxels + (x + kBlockSide * (y + kBlockSide * z));
            GpuVoxel vx = *vox;
            const float w = vx.weight;
            const float inv = 1.0f / (w + 1.0f);
            vx.sdf = (w * vx.sdf + tsdf) * inv;
            if (p.color) {
              const uint8_t* c = p.color + 3 * pixel;
              vx.r = uint8_t(RoundHalfAway((w * float(vx.r) + float(c[0])) * inv));
              vx.g = uint8_t(RoundHalfAway((w * float(vx.g) + float(c[1])) * inv));
              vx.b = uint8_t(RoundHalfAway((w * float(vx.b) + float(c[2])) * inv));
            }
            vx.weight = StdMin(w + 1.0f, p.max_weight);
            *vox = vx;
            changed = true;
          }
        }
      }
    }
  }
  // Every thread reaches this barrier (no early return above).
  const int any = __syncthreads_or(changed);
  const int tid = x + kBlockSide * (y + kBlockSide * z);
  if (any && tid < 8) {
    // Many blocks may store 1 into one flag: the same value, so no race.
    const int32_t s = FindSlot(p.table, PackBlock(bx - (tid & 1), by - ((tid >> 1) & 1), bz - ((tid >> 2) & 1)));
    if (s >= 0) p.slot_dirty[s] = 1;
  }
}

}  // namespace

cudaError_t CollectBlocks(const CollectParams& p, cudaStream_t stream) {
  const dim3 threads(16, 16);
  const dim3 grid((p.camera.width + 15) / 16, (p.camera.height + 15) / 16);
  CollectKernel<<<grid, threads, 0, stream>>>(p);
  return cudaGetLastError();
}

cudaError_t ResetBlocks(GpuVoxel* pool, uint8_t* slot_dirty, const int32_t* slots, int n, cudaStream_t stream) {
  if (n <= 0) return cudaSuccess;
  ResetKernel<<<n, 128, 0, stream>>>(pool, slot_dirty, slots, n);
  return cudaGetLastError();
}

cudaError_t IntegrateBlocks(const IntegrateParams& p, cudaStream_t stream) {
  if (p.num_work <= 0) return cudaSuccess;
  IntegrateKernel<<<p.num_work, dim3(kBlockSide, kBlockSide, kBlockSide), 0, stream>>>(p);
  return cudaGetLastError();
}

}  // namespace tandem::tsdf::cuda_internal
