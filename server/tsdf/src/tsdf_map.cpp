#include "tandem/tsdf/tsdf_map.h"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <fstream>
#include <mutex>
#include <unordered_set>

#include "tandem/common/io.h"
#include "tandem/common/parallel.h"
#include "tandem/tsdf/marching_cubes.h"

namespace tandem::tsdf {
namespace {

using Vec3f = Eigen::Vector3f;

// Packs a block index into 64 bits (21 bits per axis, +-2^20 blocks).
inline uint64_t PackBlock(int x, int y, int z) {
  constexpr int64_t kOff = 1 << 20;
  return (uint64_t(x + kOff) << 42) | (uint64_t(y + kOff) << 21) | uint64_t(z + kOff);
}
inline BlockIndex UnpackBlock(uint64_t k) {
  constexpr int64_t kOff = 1 << 20;
  constexpr uint64_t kMask = (1u << 21) - 1;
  return {int32_t(int64_t((k >> 42) & kMask) - kOff), int32_t(int64_t((k >> 21) & kMask) - kOff),
          int32_t(int64_t(k & kMask) - kOff)};
}

inline int FloorDiv(int a, int b) { return a >= 0 ? a / b : -((-a + b - 1) / b); }

bool FinitePose(const SE3& T) {
  return T.translation().allFinite() && T.quaternion().coeffs().allFinite();
}

}  // namespace

const char* BudgetPolicyName(BudgetPolicy p) {
  return p == BudgetPolicy::kRefuse ? "refuse" : "evict_farthest";
}

BlockIndex BlockOf(const Eigen::Vector3f& p, float block_size_m) {
  return {int32_t(std::floor(p.x() / block_size_m)), int32_t(std::floor(p.y() / block_size_m)),
          int32_t(std::floor(p.z() / block_size_m))};
}

Status TsdfOptions::Validate() const {
  if (!(voxel_size_m > 0 && std::isfinite(voxel_size_m))) return InvalidArgument("tsdf voxel_size_m must be positive");
  if (!(truncation_m >= voxel_size_m)) {
    return InvalidArgument("tsdf truncation_m must be at least one voxel (voxel_size_m)");
  }
  if (!(max_weight >= 1)) return InvalidArgument("tsdf max_weight must be at least 1");
  if (!(min_depth_m >= 0 && max_depth_m > min_depth_m && std::isfinite(max_depth_m))) {
    return InvalidArgument("tsdf depth range needs 0 <= min_depth_m < max_depth_m (finite)");
  }
  if (max_blocks < 0) return InvalidArgument("tsdf max_blocks must be >= 0 (0 = unlimited)");
  if (num_threads < 0) return InvalidArgument("tsdf num_threads must be >= 0 (0 = all cores)");
  return Status::Ok();
}

StatusOr<std::unique_ptr<TsdfMap>> TsdfMap::Create(const TsdfOptions& options) {
  TANDEM_RETURN_IF_ERROR(options.Validate());
  return std::unique_ptr<TsdfMap>(new TsdfMap(options));
}

const Voxel* TsdfMap::FindBlock(const BlockIndex& index) const {
  auto it = blocks_.find(index);
  return it == blocks_.end() ? nullptr : Slot(it->second.slot);
}

std::vector<BlockIndex> TsdfMap::BlockIndices() const {
  std::vector<BlockIndex> out;
  out.reserve(blocks_.size());
  for (const auto& kv : blocks_) out.push_back(kv.first);
  std::sort(out.begin(), out.end());
  return out;
}

int TsdfMap::AllocateSlot() {
  int slot;
  if (!free_slots_.empty()) {
    slot = free_slots_.back();
    free_slots_.pop_back();
  } else {
    slot = static_cast<int>(pool_.size() / kVoxelsPerBlock);
    pool_.resize(pool_.size() + kVoxelsPerBlock);
  }
  std::fill(Slot(slot), Slot(slot) + kVoxelsPerBlock, Voxel{});
  return slot;
}

void TsdfMap::MarkMeshDirty(const BlockIndex& b) {
  // Cubes of block b - d read voxels of b for d in {0, 1}^3.
  for (int dz = 0; dz < 2; ++dz) {
    for (int dy = 0; dy < 2; ++dy) {
      for (int dx = 0; dx < 2; ++dx) {
        auto it = blocks_.find({b.x - dx, b.y - dy, b.z - dz});
        if (it != blocks_.end()) it->second.mesh_dirty = true;
      }
    }
  }
}

void TsdfMap::RemoveBlock(const BlockIndex& index) {
  auto it = blocks_.find(index);
  if (it == blocks_.end()) return;
  free_slots_.push_back(it->second.slot);
  blocks_.erase(it);
  // Its mesh is cleared at the next UpdateMesh; neighbours lose border cubes.
  auto m = meshes_.find(index);
  if (m != meshes_.end()) m->second.version = UINT64_MAX;  // marks "removed, pending"
  MarkMeshDirty(index);
}

StatusOr<IntegrateStats> TsdfMap::Integrate(const DepthMap& depth, const ImageRgb* color,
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

  const float trunc = options_.truncation_m;
  const float bs = options_.block_size_m();
  const float vs = options_.voxel_size_m;
  const float dmin = std::max(options_.min_depth_m, 1e-6f);
  const float dmax = options_.max_depth_m;
  const Eigen::Matrix3f R_wc = T_world_cam.rotation().cast<float>();
  const Vec3f t_wc = T_world_cam.translation().cast<float>();
  const float fx = float(camera.fx), fy = float(camera.fy), cx = float(camera.cx), cy = float(camera.cy);
  const int W = camera.width, H = camera.height;
  const int threads = ResolveThreads(options_.num_threads);

  // 1. Blocks in the truncation band of every pixel's surface point.
  const int samples = int(std::ceil(2.0f * trunc / (0.5f * bs))) + 1;
  std::vector<std::unordered_set<uint64_t>> touched_local(threads);
  std::mutex thread_mutex;
  int thread_counter = 0;
  ParallelFor(
      size_t(H), threads,
      [&](size_t y0, size_t y1) {
        int me;
        {
          std::lock_guard<std::mutex> lock(thread_mutex);
          me = thread_counter++;
        }
        auto& set = touched_local[me];
        uint64_t last = UINT64_MAX;
        for (size_t y = y0; y < y1; ++y) {
          const float* drow = depth.row(int(y));
          for (int x = 0; x < W; ++x) {
            const float d = drow[x];
            if (!IsValidDepth(d) || d < dmin || d > dmax) continue;
            const Vec3f ray = R_wc * Vec3f((x - cx) / fx, (float(y) - cy) / fy, 1.0f);
            for (int s = 0; s < samples; ++s) {
              const float z = std::max(dmin, d - trunc + 2.0f * trunc * s / float(samples - 1));
              const Vec3f p = t_wc + ray * z;
              const uint64_t key = PackBlock(int(std::floor(p.x() / bs)), int(std::floor(p.y() / bs)),
                                             int(std::floor(p.z() / bs)));
              if (key != last) {
                set.insert(key);
                last = key;
              }
            }
          }
        }
      },
      16);
  std::unordered_set<uint64_t> touched_keys;
  for (auto& s : touched_local) {
    if (touched_keys.empty()) {
      touched_keys.swap(s);
    } else {
      touched_keys.insert(s.begin(), s.end());
    }
  }

  IntegrateStats stats;
  stats.blocks_touched = touched_keys.size();
  std::vector<BlockIndex> fresh;
  std::vector<BlockIndex> existing;
  for (uint64_t k : touched_keys) {
    const BlockIndex b = UnpackBlock(k);
    (blocks_.count(b) ? existing : fresh).push_back(b);
  }

  // 2. The memory budget.
  const Vec3f cam = t_wc;
  auto dist2 = [&](const BlockIndex& b) {
    const Vec3f c((b.x + 0.5f) * bs, (b.y + 0.5f) * bs, (b.z + 0.5f) * bs);
    return (c - cam).squaredNorm();
  };
  if (options_.max_blocks > 0 && blocks_.size() + fresh.size() > size_t(options_.max_blocks)) {
    size_t need = blocks_.size() + fresh.size() - size_t(options_.max_blocks);
    if (options_.budget_policy == BudgetPolicy::kEvictFarthest) {
      std::vector<std::pair<float, BlockIndex>> candidates;
      for (const auto& kv : blocks_) {
        if (!touched_keys.count(PackBlock(kv.first.x, kv.first.y, kv.first.z))) {
          candidates.emplace_back(dist2(kv.first), kv.first);
        }
      }
      const size_t n = std::min(need, candidates.size());
      std::partial_sort(candidates.begin(), candidates.begin() + n, candidates.end(),
                        [](const auto& a, const auto& b) { return a.first > b.first; });
      for (size_t i = 0; i < n; ++i) RemoveBlock(candidates[i].second);
      stats.blocks_evicted = n;
      need -= n;
    }
    if (need > 0) {
      // Keep the blocks nearest the camera; refuse the farthest.
      std::sort(fresh.begin(), fresh.end(), [&](const BlockIndex& a, const BlockIndex& b) { return dist2(a) < dist2(b); });
      stats.blocks_refused = need;
      fresh.resize(fresh.size() - need);
    }
  }
  for (const BlockIndex& b : fresh) blocks_[b] = BlockInfo{AllocateSlot(), false};
  stats.blocks_allocated = fresh.size();

  // 3. Update every voxel of the band's blocks, one block per task.
  std::vector<std::pair<BlockIndex, Voxel*>> work;
  work.reserve(existing.size() + fresh.size());
  for (const BlockIndex& b : existing) work.emplace_back(b, Slot(blocks_[b].slot));
  for (const BlockIndex& b : fresh) work.emplace_back(b, Slot(blocks_[b].slot));
  const Eigen::Matrix3f R_cw = R_wc.transpose();
  const Vec3f t_cw = -(R_cw * t_wc);
  const float max_w = options_.max_weight;
  std::vector<uint8_t> updated(work.size(), 0);
  ParallelFor(
      work.size(), threads,
      [&](size_t i0, size_t i1) {
        for (size_t i = i0; i < i1; ++i) {
          const BlockIndex& b = work[i].first;
          Voxel* vox = work[i].second;
          const Vec3f origin(b.x * bs + 0.5f * vs, b.y * bs + 0.5f * vs, b.z * bs + 0.5f * vs);
          bool any = false;
          for (int z = 0; z < kBlockSize; ++z) {
            for (int y = 0; y < kBlockSize; ++y) {
              const Vec3f row_w = origin + Vec3f(0, y * vs, z * vs);
              Vec3f pc = R_cw * row_w + t_cw;
              const Vec3f step = R_cw.col(0) * vs;
              for (int x = 0; x < kBlockSize; ++x, pc += step) {
                if (pc.z() < dmin) continue;
                const float inv_z = 1.0f / pc.z();
                const int u = int(std::lround(fx * pc.x() * inv_z + cx));
                const int v = int(std::lround(fy * pc.y() * inv_z + cy));
                if (u < 0 || v < 0 || u >= W || v >= H) continue;
                const float d = depth(u, v);
                if (!IsValidDepth(d) || d < dmin || d > dmax) continue;
                const float sdf = d - pc.z();
                if (sdf < -trunc) continue;
                const float tsdf = std::min(sdf, trunc);
                Voxel& vx = vox[VoxelLinearIndex(x, y, z)];
                const float w = vx.weight;
                const float inv = 1.0f / (w + 1.0f);
                vx.sdf = (w * vx.sdf + tsdf) * inv;
                if (color) {
                  const Rgb8 c = (*color)(u, v);
                  vx.r = uint8_t(std::lround((w * vx.r + c.r) * inv));
                  vx.g = uint8_t(std::lround((w * vx.g + c.g) * inv));
                  vx.b = uint8_t(std::lround((w * vx.b + c.b) * inv));
                }
                vx.weight = std::min(w + 1.0f, max_w);
                any = true;
              }
            }
          }
          updated[i] = any;
        }
      },
      4);
  for (size_t i = 0; i < work.size(); ++i) {
    if (updated[i]) MarkMeshDirty(work[i].first);
  }
  return stats;
}

namespace {

// Voxel lookups with a one-block cache, for ray-casting and sampling.
class VoxelReader {
 public:
  VoxelReader(const TsdfMap& map) : map_(map) {}
  // Global voxel coordinates.
  const Voxel* At(int gx, int gy, int gz) {
    const BlockIndex b{FloorDiv(gx, kBlockSize), FloorDiv(gy, kBlockSize), FloorDiv(gz, kBlockSize)};
    if (!(has_ && b == cached_index_)) {
      cached_ = map_.FindBlock(b);
      cached_index_ = b;
      has_ = true;
    }
    if (!cached_) return nullptr;
    return &cached_[VoxelLinearIndex(gx - b.x * kBlockSize, gy - b.y * kBlockSize, gz - b.z * kBlockSize)];
  }
  bool BlockAllocated(const BlockIndex& b) {
    if (!(has_ && b == cached_index_)) {
      cached_ = map_.FindBlock(b);
      cached_index_ = b;
      has_ = true;
    }
    return cached_ != nullptr;
  }
  // Trilinear sdf (and colour) at grid coordinates g = p / voxel - 0.5.
  bool Sample(const Vec3f& g, float* sdf, Vec3f* rgb) {
    const int x0 = int(std::floor(g.x())), y0 = int(std::floor(g.y())), z0 = int(std::floor(g.z()));
    const float ax = g.x() - x0, ay = g.y() - y0, az = g.z() - z0;
    float s = 0;
    Vec3f c = Vec3f::Zero();
    for (int k = 0; k < 8; ++k) {
      const int dx = k & 1, dy = (k >> 1) & 1, dz = (k >> 2) & 1;
      const Voxel* v = At(x0 + dx, y0 + dy, z0 + dz);
      if (!v || v->weight <= 0) return false;
      const float w = (dx ? ax : 1 - ax) * (dy ? ay : 1 - ay) * (dz ? az : 1 - az);
      s += w * v->sdf;
      if (rgb) c += w * Vec3f(v->r, v->g, v->b);
    }
    *sdf = s;
    if (rgb) *rgb = c;
    return true;
  }

 private:
  const TsdfMap& map_;
  const Voxel* cached_ = nullptr;
  BlockIndex cached_index_;
  bool has_ = false;
};

}  // namespace

bool TsdfMap::InterpolateSdf(const Eigen::Vector3f& p, float* sdf) const {
  VoxelReader reader(*this);
  return reader.Sample(p / options_.voxel_size_m - Vec3f::Constant(0.5f), sdf, nullptr);
}

StatusOr<RaycastResult> TsdfMap::Raycast(const PinholeCamera& camera, const SE3& T_world_cam,
                                         const RaycastOptions& ro) const {
  TANDEM_RETURN_IF_ERROR(camera.Validate());
  if (!FinitePose(T_world_cam)) return InvalidArgument("camera pose is not finite");
  if (!(ro.min_depth_m > 0 && ro.max_depth_m > ro.min_depth_m)) {
    return InvalidArgument("ray-cast depth range needs 0 < min_depth_m < max_depth_m");
  }
  const int W = camera.width, H = camera.height;
  RaycastResult out;
  out.depth = DepthMap(W, H, 0.0f);
  if (ro.compute_color) out.color = ImageRgb(W, H);
  if (ro.compute_normals) out.normals_world = Image<Vec3f>(W, H, Vec3f::Zero());
  const float vs = options_.voxel_size_m, inv_vs = 1.0f / vs, bs = options_.block_size_m();
  const float trunc = options_.truncation_m;
  const Eigen::Matrix3f R = T_world_cam.rotation().cast<float>();
  const Vec3f o = T_world_cam.translation().cast<float>();
  const float fx = float(camera.fx), fy = float(camera.fy), cx = float(camera.cx), cy = float(camera.cy);

  ParallelFor(
      size_t(H), options_.num_threads,
      [&](size_t y0, size_t y1) {
        VoxelReader reader(*this);
        for (size_t y = y0; y < y1; ++y) {
          for (int x = 0; x < W; ++x) {
            const Vec3f ray_c((x - cx) / fx, (float(y) - cy) / fy, 1.0f);
            const float len = ray_c.norm();
            const Vec3f dir = R * ray_c;  // world direction per unit of z-depth
            float t = ro.min_depth_m;
            float prev_t = 0, prev_sdf = 0;
            bool has_prev = false;
            float hit = 0;
            int guard = 0;
            while (t < ro.max_depth_m && ++guard < 100000) {
              const Vec3f p = o + dir * t;
              const BlockIndex b = BlockOf(p, bs);
              if (!reader.BlockAllocated(b)) {
                // Jump to where the ray leaves this empty block.
                float t_exit = ro.max_depth_m;
                for (int a = 0; a < 3; ++a) {
                  if (std::abs(dir[a]) < 1e-12f) continue;
                  const float face = (dir[a] > 0 ? ((&b.x)[a] + 1) : (&b.x)[a]) * bs;
                  t_exit = std::min(t_exit, (face - o[a]) / dir[a]);
                }
                t = std::max(t_exit, t) + 1e-4f / len;
                has_prev = false;
                continue;
              }
              float sdf;
              if (!reader.Sample(p * inv_vs - Vec3f::Constant(0.5f), &sdf, nullptr)) {
                has_prev = false;
                t += 0.5f * vs / len;
                continue;
              }
              if (has_prev && prev_sdf > 0 && sdf <= 0) {
                hit = prev_t + (t - prev_t) * prev_sdf / (prev_sdf - sdf);
                break;
              }
              prev_t = t;
              prev_sdf = sdf;
              has_prev = true;
              // Step by most of the distance to the surface, at least half a voxel.
              const float step_m = sdf > 0 ? std::max(0.8f * std::min(sdf, trunc), 0.5f * vs) : 0.5f * vs;
              t += step_m / len;
            }
            if (hit <= 0) continue;
            out.depth(x, int(y)) = hit;
            const Vec3f p = o + dir * hit;
            const Vec3f g = p * inv_vs - Vec3f::Constant(0.5f);
            if (ro.compute_color) {
              float s;
              Vec3f rgb;
              if (reader.Sample(g, &s, &rgb)) {
                out.color(x, int(y)) = Rgb8{uint8_t(std::lround(std::clamp(rgb.x(), 0.f, 255.f))),
                                            uint8_t(std::lround(std::clamp(rgb.y(), 0.f, 255.f))),
                                            uint8_t(std::lround(std::clamp(rgb.z(), 0.f, 255.f)))};
              }
            }
            if (ro.compute_normals) {
              Vec3f n;
              bool ok = true;
              for (int a = 0; a < 3 && ok; ++a) {
                Vec3f e = Vec3f::Zero();
                e[a] = 0.5f;
                float sp = 0, sm = 0;
                ok = reader.Sample(g + e, &sp, nullptr) && reader.Sample(g - e, &sm, nullptr);
                n[a] = sp - sm;
              }
              if (ok && n.norm() > 0) out.normals_world(x, int(y)) = n.normalized();
            }
          }
        }
      },
      8);
  return out;
}

TriangleMesh TsdfMap::MeshBlock(const BlockIndex& b) const {
  TriangleMesh mesh;
  // Voxels of this block and its +x/+y/+z neighbours (cubes at the border).
  const Voxel* nb[8];
  for (int k = 0; k < 8; ++k) nb[k] = FindBlock({b.x + (k & 1), b.y + ((k >> 1) & 1), b.z + ((k >> 2) & 1)});
  if (!nb[0]) return mesh;
  auto voxel = [&](int x, int y, int z) -> const Voxel* {
    const int k = (x >= kBlockSize) | ((y >= kBlockSize) << 1) | ((z >= kBlockSize) << 2);
    const Voxel* blk = nb[k];
    if (!blk) return nullptr;
    return &blk[VoxelLinearIndex(x & (kBlockSize - 1), y & (kBlockSize - 1), z & (kBlockSize - 1))];
  };
  const float vs = options_.voxel_size_m;
  const int gx0 = b.x * kBlockSize, gy0 = b.y * kBlockSize, gz0 = b.z * kBlockSize;
  // Vertex per (edge start voxel, axis), shared by the cubes of this block.
  constexpr int kE = kBlockSize + 1;
  std::vector<int> edge_vertex(size_t(kE) * kE * kE * 3, -1);
  const auto& cases = CubeCases();
  for (int z = 0; z < kBlockSize; ++z) {
    for (int y = 0; y < kBlockSize; ++y) {
      for (int x = 0; x < kBlockSize; ++x) {
        const Voxel* c[8];
        int mask = 0;
        bool ok = true;
        for (int k = 0; k < 8 && ok; ++k) {
          c[k] = voxel(x + (k & 1), y + ((k >> 1) & 1), z + ((k >> 2) & 1));
          ok = c[k] && c[k]->weight > 0;
          if (ok && c[k]->sdf < 0) mask |= 1 << k;
        }
        if (!ok || mask == 0 || mask == 255) continue;
        const CubeCase& cc = cases[mask];
        for (int t = 0; t < cc.num_triangles; ++t) {
          Eigen::Vector3i tri;
          for (int j = 0; j < 3; ++j) {
            const int e = cc.edges[t][j];
            const int a = kEdgeCorners[e][0], bb = kEdgeCorners[e][1];
            const int sx = x + (a & 1), sy = y + ((a >> 1) & 1), sz = z + ((a >> 2) & 1);
            const int axis = e / 4;
            int& vid = edge_vertex[((size_t(sz) * kE + sy) * kE + sx) * 3 + axis];
            if (vid < 0) {
              const float sa = c[a]->sdf, sb = c[bb]->sdf;
              const float alpha = sa / (sa - sb);
              // From global voxel coordinates, so a neighbouring block that
              // computes the same border vertex gets bit-identical numbers.
              Vec3f p((gx0 + sx + 0.5f) * vs, (gy0 + sy + 0.5f) * vs, (gz0 + sz + 0.5f) * vs);
              p[axis] += alpha * vs;
              vid = int(mesh.vertices.size());
              mesh.vertices.push_back(p);
              auto mix = [alpha](uint8_t u, uint8_t w) { return uint8_t(std::lround(u + alpha * (float(w) - u))); };
              mesh.colors.push_back(Rgb8{mix(c[a]->r, c[bb]->r), mix(c[a]->g, c[bb]->g), mix(c[a]->b, c[bb]->b)});
            }
            tri[j] = vid;
          }
          mesh.triangles.push_back(tri);
        }
      }
    }
  }
  return mesh;
}

size_t TsdfMap::UpdateMesh() {
  std::vector<BlockIndex> dirty;
  for (auto& kv : blocks_) {
    if (kv.second.mesh_dirty) dirty.push_back(kv.first);
  }
  std::vector<BlockIndex> removed;
  for (const auto& kv : meshes_) {
    if (kv.second.version == UINT64_MAX) removed.push_back(kv.first);
  }
  if (dirty.empty() && removed.empty()) return 0;
  ++generation_;
  std::vector<TriangleMesh> results(dirty.size());
  ParallelFor(dirty.size(), options_.num_threads, [&](size_t i0, size_t i1) {
    for (size_t i = i0; i < i1; ++i) results[i] = MeshBlock(dirty[i]);
  });
  for (const BlockIndex& b : removed) meshes_[b] = BlockMesh{b, generation_, {}};
  for (size_t i = 0; i < dirty.size(); ++i) {
    blocks_[dirty[i]].mesh_dirty = false;
    auto it = meshes_.find(dirty[i]);
    // A block that never had a surface and still has none is not news.
    if (results[i].empty() && (it == meshes_.end() || it->second.mesh.empty())) continue;
    meshes_[dirty[i]] = BlockMesh{dirty[i], generation_, std::move(results[i])};
  }
  return dirty.size() + removed.size();
}

MeshDelta TsdfMap::MeshChangesSince(uint64_t since) const {
  MeshDelta d;
  d.generation = generation_;
  for (const auto& kv : meshes_) {
    const BlockMesh& m = kv.second;
    if (m.version == UINT64_MAX || m.version <= since) continue;
    if (since == 0 && m.mesh.empty()) continue;
    d.blocks.push_back(m);
  }
  std::sort(d.blocks.begin(), d.blocks.end(), [](const BlockMesh& a, const BlockMesh& b) { return a.index < b.index; });
  return d;
}

TriangleMesh TsdfMap::ExtractMesh() const {
  std::vector<BlockIndex> order;
  for (const auto& kv : meshes_) {
    if (kv.second.version != UINT64_MAX && !kv.second.mesh.empty()) order.push_back(kv.first);
  }
  std::sort(order.begin(), order.end());
  TriangleMesh out;
  for (const BlockIndex& b : order) out.Append(meshes_.at(b).mesh);
  return out;
}

// ---------------------------------------------------------------- files ----

namespace {
constexpr char kMagic[8] = {'T', 'N', 'D', 'M', 'T', 'S', 'D', 'F'};
constexpr uint32_t kFormatVersion = 1;

template <typename T>
void Put(std::string* s, const T& v) {
  s->append(reinterpret_cast<const char*>(&v), sizeof(T));
}
template <typename T>
bool Take(const std::string& s, size_t* pos, T* v) {
  if (*pos + sizeof(T) > s.size()) return false;
  std::memcpy(v, s.data() + *pos, sizeof(T));
  *pos += sizeof(T);
  return true;
}
}  // namespace

Status TsdfMap::Save(const std::string& path) const {
  std::string buf;
  buf.reserve(64 + blocks_.size() * (12 + kVoxelsPerBlock * sizeof(Voxel)));
  buf.append(kMagic, 8);
  Put(&buf, kFormatVersion);
  Put(&buf, options_.voxel_size_m);
  Put(&buf, options_.truncation_m);
  Put(&buf, options_.max_weight);
  Put(&buf, options_.min_depth_m);
  Put(&buf, options_.max_depth_m);
  Put(&buf, int32_t(options_.max_blocks));
  Put(&buf, int32_t(options_.budget_policy));
  Put(&buf, uint64_t(blocks_.size()));
  for (const BlockIndex& b : BlockIndices()) {
    Put(&buf, b.x);
    Put(&buf, b.y);
    Put(&buf, b.z);
    buf.append(reinterpret_cast<const char*>(FindBlock(b)), kVoxelsPerBlock * sizeof(Voxel));
  }
  Put(&buf, Crc32(buf.data(), buf.size()));
  // Write to a temporary name first so a crash never leaves half a map.
  const std::string tmp = path + ".tmp";
  TANDEM_RETURN_IF_ERROR(WriteFile(tmp, buf));
  if (std::rename(tmp.c_str(), path.c_str()) != 0) return Internal("cannot rename '" + tmp + "' to '" + path + "'");
  return Status::Ok();
}

StatusOr<std::unique_ptr<TsdfMap>> TsdfMap::Load(const std::string& path) {
  TANDEM_ASSIGN_OR_RETURN(std::string buf, ReadFile(path));
  const std::string where = "TSDF map '" + path + "'";
  if (buf.size() < 8 + 4 + 4 || std::memcmp(buf.data(), kMagic, 8) != 0) {
    return DataLoss(where + " is not a TSDF map file (bad magic)");
  }
  uint32_t stored_crc;
  std::memcpy(&stored_crc, buf.data() + buf.size() - 4, 4);
  if (Crc32(buf.data(), buf.size() - 4) != stored_crc) return DataLoss(where + " is corrupt (checksum mismatch)");
  size_t pos = 8;
  uint32_t version;
  TsdfOptions o;
  int32_t max_blocks, policy;
  uint64_t n;
  if (!Take(buf, &pos, &version)) return DataLoss(where + " is truncated");
  if (version != kFormatVersion) {
    return DataLoss(where + " has format version " + std::to_string(version) + "; this build reads version " +
                    std::to_string(kFormatVersion));
  }
  if (!(Take(buf, &pos, &o.voxel_size_m) && Take(buf, &pos, &o.truncation_m) && Take(buf, &pos, &o.max_weight) &&
        Take(buf, &pos, &o.min_depth_m) && Take(buf, &pos, &o.max_depth_m) && Take(buf, &pos, &max_blocks) &&
        Take(buf, &pos, &policy) && Take(buf, &pos, &n))) {
    return DataLoss(where + " is truncated in its header");
  }
  o.max_blocks = max_blocks;
  if (policy != int32_t(BudgetPolicy::kRefuse) && policy != int32_t(BudgetPolicy::kEvictFarthest)) {
    return DataLoss(where + " has an unknown budget policy");
  }
  o.budget_policy = BudgetPolicy(policy);
  Status valid = o.Validate();
  if (!valid.ok()) return DataLoss(where + ": " + valid.message());
  const size_t block_bytes = 12 + kVoxelsPerBlock * sizeof(Voxel);
  if (n > (buf.size() - pos) / block_bytes || pos + n * block_bytes + 4 != buf.size()) {
    return DataLoss(where + " has the wrong size for " + std::to_string(n) + " blocks");
  }
  auto map = std::unique_ptr<TsdfMap>(new TsdfMap(o));
  for (uint64_t i = 0; i < n; ++i) {
    BlockIndex b;
    Take(buf, &pos, &b.x);
    Take(buf, &pos, &b.y);
    Take(buf, &pos, &b.z);
    if (map->blocks_.count(b)) return DataLoss(where + " lists a block twice");
    const int slot = map->AllocateSlot();
    std::memcpy(map->Slot(slot), buf.data() + pos, kVoxelsPerBlock * sizeof(Voxel));
    pos += kVoxelsPerBlock * sizeof(Voxel);
    map->blocks_[b] = BlockInfo{slot, true};
  }
  return map;
}

}  // namespace tandem::tsdf
