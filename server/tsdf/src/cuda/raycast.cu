// Ray-casting: one thread per pixel, the loop of TsdfMap::Raycast.
#include "device_common.cuh"

namespace tandem::tsdf::cuda_internal {
namespace {

// Voxel lookups with a one-block cache (the CPU's VoxelReader).
class VoxelReader {
 public:
  __device__ VoxelReader(const HashTableView& table, const GpuVoxel* pool) : table_(table), pool_(pool) {}

  __device__ const GpuVoxel* Block(int bx, int by, int bz) {
    if (!(has_ && bx == cx_ && by == cy_ && bz == cz_)) {
      const int32_t slot = FindSlot(table_, PackBlock(bx, by, bz));
      cached_ = slot < 0 ? nullptr : pool_ + size_t(slot) * kBlockVoxels;
      cx_ = bx;
      cy_ = by;
      cz_ = bz;
      has_ = true;
    }
    return cached_;
  }
  __device__ const GpuVoxel* At(int gx, int gy, int gz) {
    const int bx = FloorDiv(gx, kBlockSide), by = FloorDiv(gy, kBlockSide), bz = FloorDiv(gz, kBlockSide);
    const GpuVoxel* b = Block(bx, by, bz);
    if (!b) return nullptr;
    return b + ((gx - bx * kBlockSide) + kBlockSide * ((gy - by * kBlockSide) + kBlockSide * (gz - bz * kBlockSide)));
  }
  // Trilinear sdf (and colour) at grid coordinates g = p / voxel - 0.5.
  __device__ bool Sample(float gx, float gy, float gz, float* sdf, Float3* rgb) {
    const float fx0 = floorf(gx), fy0 = floorf(gy), fz0 = floorf(gz);
    // Far outside any block the int conversion would be undefined.
    if (!(fabsf(fx0) < 1e9f && fabsf(fy0) < 1e9f && fabsf(fz0) < 1e9f)) return false;
    const int x0 = int(fx0), y0 = int(fy0), z0 = int(fz0);
    const float ax = gx - float(x0), ay = gy - float(y0), az = gz - float(z0);
    float s = 0;
    Float3 c{0.0f, 0.0f, 0.0f};
    for (int k = 0; k < 8; ++k) {
      const int dx = k & 1, dy = (k >> 1) & 1, dz = (k >> 2) & 1;
      const GpuVoxel* v = At(x0 + dx, y0 + dy, z0 + dz);
      if (!v || v->weight <= 0) return false;
      const float w = (dx ? ax : 1 - ax) * (dy ? ay : 1 - ay) * (dz ? az : 1 - az);
      s += w * v->sdf;
      if (rgb) c = {c.x + w * float(v->r), c.y + w * float(v->g), c.z + w * float(v->b)};
    }
    *sdf = s;
    if (rgb) *rgb = c;
    return true;
  }

 private:
  HashTableView table_;
  const GpuVoxel* pool_;
  const GpuVoxel* cached_ = nullptr;
  int cx_ = 0, cy_ = 0, cz_ = 0;
  bool has_ = false;
};

__device__ int BlockCoord(float p, float bs) {
  const float f = floorf(p / bs);
  return fabsf(f) < 1e9f ? int(f) : 0;  // |p| <= max depth in practice
}

// TsdfMap::Raycast's step rules and start margin (src/lane_ops.h: SampleStep,
// FailedSampleStep; tsdf_map.cpp: kRayStartMargin), in metres along the ray.
__device__ __forceinline__ float SampleStep(float sdf, float vs, float trunc) {
  return sdf > 0 ? StdMax(StdMin(sdf, trunc), 0.5f * vs) : 0.5f * vs;
}
__device__ __forceinline__ float FailedSampleStep(const GpuVoxel* v, float vs, float trunc) {
  if (v && v->weight > 0 && v->sdf > 0) return StdMax(StdMin(v->sdf, trunc) - vs, 0.5f * vs);
  return 0.5f * vs;
}
constexpr float kRayStartMargin = 0.05f;

__device__ uint8_t ToByte(float v) { return uint8_t(RoundHalfAway(StdClamp(v, 0.f, 255.f))); }

// The tile pass, one thread per pool slot: per tile the nearest corner depth
// of the blocks that may cover it. (TsdfMap::Raycast also bounds it by each
// block's slabs, which only moves rays' starts within the empty space before
// their first block: the results are the same.)
__global__ void TileStartKernel(TileStartParams p) {
  const int i = blockIdx.x * blockDim.x + threadIdx.x;
  if (i >= p.num_keys) return;
  const uint64_t key = p.keys[i];
  if (key == kEmptyKey) return;
  constexpr uint64_t kMask = (uint64_t(1) << 21) - 1;
  const int bx = int(int64_t((key >> 42) & kMask) - kPackOffset);
  const int by = int(int64_t((key >> 21) & kMask) - kPackOffset);
  const int bz = int(int64_t(key & kMask) - kPackOffset);
  const float* R = p.T_cam_world.R;  // R_cw, row-major
  const float* o = p.T_cam_world.t;  // camera centre (world)
  const float bs = p.block_size;
  const Float3 c0 = MatVec(R, float(bx) * bs - o[0], float(by) * bs - o[1], float(bz) * bs - o[2]);
  const float inf = __int_as_float(0x7f800000);
  float z_min = inf, z_max = -inf, u_min = inf, u_max = -inf, v_min = inf, v_max = -inf;
  for (int k = 0; k < 8; ++k) {
    const float ax = float(k & 1) * bs, ay = float((k >> 1) & 1) * bs, az = float((k >> 2) & 1) * bs;
    // corner0 + col(0) * ax + col(1) * ay + col(2) * az, summed left to right.
    const float pcx = ((c0.x + R[0] * ax) + R[1] * ay) + R[2] * az;
    const float pcy = ((c0.y + R[3] * ax) + R[4] * ay) + R[5] * az;
    const float pcz = ((c0.z + R[6] * ax) + R[7] * ay) + R[8] * az;
    z_min = StdMin(z_min, pcz);
    z_max = StdMax(z_max, pcz);
    if (pcz > 1e-4f) {
      const float u = p.camera.fx * pcx / pcz + p.camera.cx, v = p.camera.fy * pcy / pcz + p.camera.cy;
      u_min = StdMin(u_min, u);
      u_max = StdMax(u_max, u);
      v_min = StdMin(v_min, v);
      v_max = StdMax(v_max, v);
    }
  }
  if (z_max < p.min_depth || z_min >= p.max_depth) return;  // never reached by the march
  const int W = p.camera.width, H = p.camera.height;
  int tx0 = 0, tx1 = p.tiles_x - 1, ty0 = 0, ty1 = p.tiles_y - 1;
  if (z_min > 1e-3f) {  // wholly in front: the corners' bounding box holds its projection
    if (u_max < -1.0f || v_max < -1.0f || u_min > float(W) || v_min > float(H)) return;
    // Clamped before the int conversion (the bounds are clamped to the image below anyway).
    const float big = 1e7f;
    tx0 = max(0, int(floorf(StdClamp(u_min, -big, big))) - 1) / kTileSide;
    tx1 = min(W - 1, int(ceilf(StdClamp(u_max, -big, big))) + 1) / kTileSide;
    ty0 = max(0, int(floorf(StdClamp(v_min, -big, big))) - 1) / kTileSide;
    ty1 = min(H - 1, int(ceilf(StdClamp(v_max, -big, big))) + 1) / kTileSide;
  }
  // Non-negative floats order like their bits as ints; the ray start is
  // max(min_depth, z - bs / 2) > 0, so clamping z at 0 changes no start.
  const int bits = __float_as_int(StdMax(z_min, 0.0f));
  for (int ty = ty0; ty <= ty1; ++ty) {
    for (int tx = tx0; tx <= tx1; ++tx) atomicMin(&p.tiles[ty * p.tiles_x + tx], bits);
  }
}

__global__ void __launch_bounds__(128) RaycastKernel(RaycastParams p) {
  const int x = blockIdx.x * blockDim.x + threadIdx.x;
  const int y = blockIdx.y * blockDim.y + threadIdx.y;
  if (x >= p.camera.width || y >= p.camera.height) return;
  const size_t pixel = size_t(y) * p.camera.width + x;
  VoxelReader reader(p.table, p.pool);
  const float vs = p.voxel_size, inv_vs = p.inv_voxel_size, bs = p.block_size, trunc = p.truncation;
  const float* o = p.T_world_cam.t;
  const float rcx = (float(x) - p.camera.cx) / p.camera.fx, rcy = (float(y) - p.camera.cy) / p.camera.fy;
  const float len = sqrtf(SquaredNorm(rcx, rcy, 1.0f));
  const Float3 dir3 = MatVec(p.T_world_cam.R, rcx, rcy, 1.0f);  // world direction per unit of z-depth
  const float dir[3] = {dir3.x, dir3.y, dir3.z};

  // The ray start: a little before the nearest block of this pixel's tile,
  // or no march at all where no block covers the tile.
  const float tile_z = __int_as_float(p.tiles[(y / kTileSide) * ((p.camera.width + kTileSide - 1) / kTileSide) +
                                              x / kTileSide]);
  const bool no_block = !(tile_z < 1e38f);
  float t = no_block ? p.max_depth : StdMax(p.min_depth, tile_z - kRayStartMargin * bs);
  float prev_t = 0, prev_sdf = 0;
  bool has_prev = false;
  float hit = 0;
  int guard = 0;
  while (t < p.max_depth && ++guard < 100000) {
    const float px = o[0] + dir[0] * t, py = o[1] + dir[1] * t, pz = o[2] + dir[2] * t;
    const int b[3] = {BlockCoord(px, bs), BlockCoord(py, bs), BlockCoord(pz, bs)};
    if (!reader.Block(b[0], b[1], b[2])) {
      // Jump to where the ray leaves this empty block.
      float t_exit = p.max_depth;
      for (int a = 0; a < 3; ++a) {
        if (fabsf(dir[a]) < 1e-12f) continue;
        const float face = float(dir[a] > 0 ? b[a] + 1 : b[a]) * bs;
        t_exit = StdMin(t_exit, (face - o[a]) / dir[a]);
      }
      t = StdMax(t_exit, t) + 1e-4f / len;
      has_prev = false;
      continue;
    }
    float sdf;
    if (!reader.Sample(px * inv_vs - 0.5f, py * inv_vs - 0.5f, pz * inv_vs - 0.5f, &sdf, nullptr)) {
      // The voxel holding p: its block b is allocated, so p is within the
      // int range (nearest-voxel rule of the CPU's FailedSampleStep).
      const GpuVoxel* v = reader.At(int(floorf(px * inv_vs)), int(floorf(py * inv_vs)), int(floorf(pz * inv_vs)));
      has_prev = false;
      t += FailedSampleStep(v, vs, trunc) / len;
      continue;
    }
    if (has_prev && prev_sdf > 0 && sdf <= 0) {
      hit = prev_t + (t - prev_t) * prev_sdf / (prev_sdf - sdf);
      break;
    }
    prev_t = t;
    prev_sdf = sdf;
    has_prev = true;
    t += SampleStep(sdf, vs, trunc) / len;
  }

  uint8_t rgb_out[3] = {0, 0, 0};
  float normal[3] = {0, 0, 0};
  if (hit > 0) {
    const float hx = o[0] + dir[0] * hit, hy = o[1] + dir[1] * hit, hz = o[2] + dir[2] * hit;
    const float g[3] = {hx * inv_vs - 0.5f, hy * inv_vs - 0.5f, hz * inv_vs - 0.5f};
    if (p.color) {
      float s;
      Float3 c;
      if (reader.Sample(g[0], g[1], g[2], &s, &c)) {
        rgb_out[0] = ToByte(c.x);
        rgb_out[1] = ToByte(c.y);
        rgb_out[2] = ToByte(c.z);
      }
    }
    if (p.normals) {
      float n[3] = {0, 0, 0};
      bool ok = true;
      for (int a = 0; a < 3 && ok; ++a) {
        float e[3] = {0.0f, 0.0f, 0.0f};
        e[a] = 0.5f;
        float sp = 0, sm = 0;
        ok = reader.Sample(g[0] + e[0], g[1] + e[1], g[2] + e[2], &sp, nullptr) &&
             reader.Sample(g[0] - e[0], g[1] - e[1], g[2] - e[2], &sm, nullptr);
        n[a] = sp - sm;
      }
      const float sq = SquaredNorm(n[0], n[1], n[2]);
      // Eigen: norm() > 0, then n / sqrt(squaredNorm).
      if (ok && sqrtf(sq) > 0) {
        const float norm = sqrtf(sq);
        normal[0] = n[0] / norm;
        normal[1] = n[1] / norm;
        normal[2] = n[2] / norm;
      }
    }
  }
  p.depth[pixel] = hit > 0 ? hit : 0.0f;
  if (p.color) {
    p.color[3 * pixel] = rgb_out[0];
    p.color[3 * pixel + 1] = rgb_out[1];
    p.color[3 * pixel + 2] = rgb_out[2];
  }
  if (p.normals) {
    p.normals[3 * pixel] = normal[0];
    p.normals[3 * pixel + 1] = normal[1];
    p.normals[3 * pixel + 2] = normal[2];
  }
}

}  // namespace

cudaError_t TileStarts(const TileStartParams& p, cudaStream_t stream) {
  if (p.num_keys <= 0) return cudaSuccess;
  TileStartKernel<<<(p.num_keys + 127) / 128, 128, 0, stream>>>(p);
  return cudaGetLastError();
}

cudaError_t Raycast(const RaycastParams& p, cudaStream_t stream) {
  const dim3 threads(16, 8);
  const dim3 grid((p.camera.width + 15) / 16, (p.camera.height + 7) / 8);
  RaycastKernel<<<grid, threads, 0, stream>>>(p);
  return cudaGetLastError();
}

}  // namespace tandem::tsdf::cuda_internal
