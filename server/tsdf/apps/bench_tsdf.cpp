// Benchmark of the voxel-hashed TSDF: per-frame integrate, ray-cast (depth +
// colour at the frame's pose) and incremental meshing (UpdateMesh of the
// blocks the frame changed) on a rendered sequence, for our CPU map, Open3D
// 0.16's VoxelBlockGrid on the CPU (same voxel size, 8^3 blocks, truncation,
// depth range) and, where built and a GPU is present, our CUDA map. Prints
// tables and a depth cross-check against Open3D; it passes or fails nothing.
//
//   tandem_bench_tsdf [--frames N] [--warmup N] [--width W] [--height H]
//                     [--threads N] [--voxel M] [--depth-max M] [--seed N]
//                     [--no-open3d] [--cuda-only] [--no-kernel-timing]
//                     [--save-raycasts FILE] [--compare-raycasts FILE]
//
// For the CUDA map every stage is also timed on the device: CUDA events
// around its kernels alone (CudaTsdfMap::set_kernel_timing), printed next to
// the wall-clock time to host results, with the difference (host work,
// synchronisations, copies). --no-kernel-timing leaves the events out (a few
// event records per call) to check that they do not move the wall-clock
// times.
//
// --threads N (default: all cores) is the thread count of both CPU maps:
// Open3D is given it through OMP_NUM_THREADS and omp_set_num_threads (it
// ignores the latter alone and takes every physical core).
//
// --save-raycasts / --compare-raycasts keep our CPU ray-casts of ~20 frames
// in a file / compare with such a file, to check that an optimisation of the
// map changed nothing (the checksums line says the same for bit-exactness).

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <fstream>
#include <memory>
#include <numeric>
#include <string>
#include <thread>
#include <type_traits>
#include <vector>

#include "tandem/common/camera.h"
#include "tandem/common/geometry.h"
#include "tandem/common/image.h"
#include "tandem/common/mesh.h"
#include "tandem/tsdf/tsdf_map.h"

#if defined(TANDEM_BENCH_HAVE_RENDER)
#include "tandem/render/renderer.h"
#include "tandem/render/scene.h"
#include "tandem/render/trajectory.h"
#endif
#if defined(TANDEM_BENCH_HAVE_OPEN3D)
#include <omp.h>

#include <open3d/core/Tensor.h>
#include <open3d/t/geometry/Image.h>
#include <open3d/t/geometry/VoxelBlockGrid.h>
#include <open3d/utility/Logging.h>
#endif
#if defined(TANDEM_BENCH_HAVE_CUDA)
#include "tandem/tsdf/tsdf_map_cuda.h"
#endif

namespace {

using namespace tandem;
using namespace tandem::tsdf;
using Clock = std::chrono::steady_clock;

double MsSince(Clock::time_point start) {
  return std::chrono::duration<double, std::milli>(Clock::now() - start).count();
}

struct Settings {
  int frames = 60;
  int warmup = 5;
  int width = 640, height = 480;
  int threads = 0;  // 0 = all cores
  float voxel_m = 0.01f;
  float depth_max_m = 10.0f;  // the map's default: the whole room is integrated
  uint64_t seed = 1;
  bool open3d = true;
  bool cuda_only = false;
  bool kernel_timing = true;  // CUDA map: device time of the kernels alone
  std::string save_path, compare_path;
};

struct Sequence {
  std::string source;
  PinholeCamera camera;
  std::vector<SE3> poses;
  std::vector<DepthMap> depth;
  std::vector<ImageRgb> color;
};

// ------------------------------------------------------------------ frames --

#if defined(TANDEM_BENCH_HAVE_RENDER)
bool RenderSequence(const Settings& s, Sequence* seq, std::string* error) {
  const StatusOr<render::Scene> scene = render::GenerateScene(render::SceneOptions{}, s.seed);
  if (!scene.ok()) {
    *error = scene.status().ToString();
    return false;
  }
  render::TrajectoryOptions trajectory;
  trajectory.num_frames = s.frames;
  StatusOr<std::vector<SE3>> poses = render::GenerateTrajectory(*scene, trajectory, s.seed);
  if (!poses.ok()) {
    *error = poses.status().ToString();
    return false;
  }
  seq->camera = render::DefaultCamera().Resized(s.width, s.height);
  seq->poses = std::move(*poses);
  render::RenderOptions options;
  options.num_threads = s.threads;
  const render::Renderer renderer(*scene, seq->camera, options);
  for (const SE3& T_world_cam : seq->poses) {
    render::RenderedFrame frame = renderer.Render(T_world_cam);
    seq->depth.push_back(std::move(frame.depth));
    seq->color.push_back(std::move(frame.rgb));
  }
  char buf[160];
  std::snprintf(buf, sizeof(buf), "tandem_render scene (seed %llu, %zu objects, room %.1f x %.1f x %.1f m)",
                static_cast<unsigned long long>(s.seed), scene->objects().size(), scene->room_size_m().x(),
                scene->room_size_m().y(), scene->room_size_m().z());
  seq->source = buf;
  return true;
}
#endif

// The fallback when the renderer is not built: a 6 x 5 x 3 m room with
// checkered walls and a few spheres, ray-cast analytically, seen from a
// camera circling the room's centre.
void AnalyticSequence(const Settings& s, Sequence* seq) {
  using Vec3 = Eigen::Vector3d;
  const Vec3 room(6.0, 5.0, 3.0);
  struct Sphere {
    Vec3 c;
    double r;
    Rgb8 rgb;
  };
  const Sphere spheres[] = {{{1.2, 1.0, 0.5}, 0.5, {200, 60, 40}},
                            {{4.8, 1.1, 0.8}, 0.6, {40, 180, 60}},
                            {{4.6, 3.9, 0.4}, 0.4, {50, 70, 210}},
                            {{1.3, 4.0, 1.0}, 0.7, {220, 200, 40}},
                            {{3.0, 2.5, 2.6}, 0.3, {180, 180, 180}}};
  const double f = 420.0 * s.width / 640.0;
  seq->camera = PinholeCamera{f, f, 0.5 * s.width - 0.5, 0.5 * s.height - 0.5, s.width, s.height};
  seq->source = "analytic room 6 x 5 x 3 m with 5 spheres (tandem_render not built)";
  for (int i = 0; i < s.frames; ++i) {
    const double a = 2.0 * M_PI * i / 300.0;
    const Vec3 centre(3.0 + 0.6 * std::cos(a), 2.5 + 0.5 * std::sin(a), 1.4 + 0.1 * std::sin(3 * a));
    const Vec3 target(3.0 + 2.0 * std::cos(a + 1.2), 2.5 + 1.8 * std::sin(a + 1.2), 1.0);
    const Vec3 z = (target - centre).normalized();
    const Vec3 x = z.cross(Vec3::UnitZ()).normalized();
    const Vec3 y = z.cross(x);
    Eigen::Matrix3d R;
    R << x, y, z;
    const SE3 T_world_cam(R, centre);
    DepthMap depth(s.width, s.height, 0.0f);
    ImageRgb color(s.width, s.height);
    for (int v = 0; v < s.height; ++v) {
      for (int u = 0; u < s.width; ++u) {
        const Vec3 ray_cam = seq->camera.Unproject(u, v, 1.0);  // z = 1
        const Vec3 d = R * ray_cam;
        double t_best = 1e30;
        Rgb8 rgb{};
        for (int k = 0; k < 3; ++k) {  // inside the box: the exit face
          if (std::abs(d[k]) < 1e-12) continue;
          const double t = ((d[k] > 0 ? room[k] : 0.0) - centre[k]) / d[k];
          if (t > 0 && t < t_best) {
            t_best = t;
            const Vec3 p = centre + t * d;
            const int checker = (int(std::floor(p[(k + 1) % 3] / 0.25)) + int(std::floor(p[(k + 2) % 3] / 0.25))) & 1;
            const uint8_t level = uint8_t(checker ? 90 + 40 * k : 160 + 30 * k);
            rgb = Rgb8{level, uint8_t(level - 20), uint8_t(255 - level)};
          }
        }
        for (const Sphere& sp : spheres) {
          const Vec3 oc = centre - sp.c;
          const double b = oc.dot(d), c = oc.squaredNorm() - sp.r * sp.r, dd = d.squaredNorm();
          const double disc = b * b - dd * c;
          if (disc < 0) continue;
          const double t = (-b - std::sqrt(disc)) / dd;
          if (t > 0 && t < t_best) {
            t_best = t;
            rgb = sp.rgb;
          }
        }
        depth(u, v) = float(t_best);  // t along a z = 1 ray is z-depth
        color(u, v) = rgb;
      }
    }
    seq->poses.push_back(T_world_cam);
    seq->depth.push_back(std::move(depth));
    seq->color.push_back(std::move(color));
  }
}

// ------------------------------------------------------------------ timing --

struct Summary {
  double median = 0, mean = 0;
};

Summary Summarise(std::vector<double> v) {
  if (v.empty()) return {};
  Summary s;
  s.mean = std::accumulate(v.begin(), v.end(), 0.0) / double(v.size());
  std::sort(v.begin(), v.end());
  s.median = v.size() % 2 ? v[v.size() / 2] : 0.5 * (v[v.size() / 2 - 1] + v[v.size() / 2]);
  return s;
}

// Per-frame times (after the warm-up) and counts of one implementation.
struct RunResult {
  std::string name;
  bool ran = false;
  std::vector<double> integrate_ms, raycast_ms, mesh_ms, delta_ms, block_coords_ms;
  // CUDA map with kernel timing: device time of each stage's kernels alone.
  std::vector<double> integrate_kernel_ms, raycast_kernel_ms, mesh_kernel_ms;
  double blocks_touched = 0, blocks_remeshed = 0;  // summed over the measured frames
  size_t num_blocks = 0, bytes_per_block = 0, total_bytes = 0;
  bool has_mesh = true;
  std::vector<int> kept_frames;  // frames whose ray-cast is kept for the cross-check
  std::vector<DepthMap> kept_depth;
  std::vector<ImageRgb> kept_color;
};

bool MeasuredFrame(const Settings& s, int i) { return i >= s.warmup || s.frames <= s.warmup; }

// At most ~20 frames spread over the measured part keep their ray-cast.
bool KeptFrame(const Settings& s, int i) {
  if (!MeasuredFrame(s, i)) return false;
  const int first = s.frames <= s.warmup ? 0 : s.warmup;
  const int stride = std::max(1, (s.frames - first) / 20);
  return (i - first) % stride == 0;
}

TsdfOptions MapOptions(const Settings& s) {
  TsdfOptions o;
  o.voxel_size_m = s.voxel_m;
  o.truncation_m = 4.0f * s.voxel_m;
  o.max_weight = 64.0f;
  o.max_depth_m = s.depth_max_m;
  o.num_threads = s.threads;
  return o;
}

RaycastOptions CastOptions(const Settings& s) {
  RaycastOptions r;
  r.min_depth_m = 0.05f;
  r.max_depth_m = s.depth_max_m;
  r.compute_color = true;
  return r;
}

// One implementation, driven frame by frame. The implementations take turns
// on each frame, so load from elsewhere on the machine hits them alike.
class Runner {
 public:
  virtual ~Runner() = default;
  /// Integrates, ray-casts (and meshes) frame i; false on failure.
  virtual bool Step(int i) = 0;
  /// Fills the block and memory counts.
  virtual void Finish() = 0;
  RunResult result;
};

// Waits for work a call left queued: nothing for the CPU map; the CUDA map's
// Integrate returns with its voxel update queued on the map's stream, which
// is drained here so that the integrate time includes it.
template <typename Map>
void WaitForQueuedWork(const Map&) {}
// Device time of the kernels of the last Integrate / Raycast / UpdateMesh:
// only the CUDA map has it.
template <typename Map>
void EnableKernelTiming(Map*) {}
template <typename Map>
bool ReadKernelTimes(const Map&, double*, double*, double*) {
  return false;
}
#if defined(TANDEM_BENCH_HAVE_CUDA)
template <>
void WaitForQueuedWork<CudaTsdfMap>(const CudaTsdfMap& map) {
  cudaStreamSynchronize(map.stream());
}
template <>
void EnableKernelTiming<CudaTsdfMap>(CudaTsdfMap* map) {
  map->set_kernel_timing(true);
}
template <>
bool ReadKernelTimes<CudaTsdfMap>(const CudaTsdfMap& map, double* integrate_ms, double* raycast_ms, double* mesh_ms) {
  const StatusOr<CudaKernelTimes> t = map.kernel_times();
  if (!t.ok()) {
    std::fprintf(stderr, "ours-cuda: kernel times: %s\n", t.status().ToString().c_str());
    return false;
  }
  *integrate_ms = t->integrate_ms;
  *raycast_ms = t->raycast_ms;
  *mesh_ms = t->mesh_ms;
  return true;
}
#endif

// One of our maps (TsdfMap or CudaTsdfMap: the same methods). Each timed
// stage ends when its work is done (Raycast and UpdateMesh return host
// results; Integrate is followed by WaitForQueuedWork), so wall-clock
// times are right.
template <typename Map>
class OursRunner : public Runner {
 public:
  OursRunner(std::string name, std::unique_ptr<Map> map, const Settings& s, const Sequence& seq)
      : map_(std::move(map)), s_(s), seq_(seq) {
    result.name = std::move(name);
    if (s_.kernel_timing) EnableKernelTiming(map_.get());
  }
  const Map& map() const { return *map_; }

  bool Step(int i) override {
    RunResult* r = &result;
    auto t0 = Clock::now();
    auto stats = map_->Integrate(seq_.depth[i], &seq_.color[i], seq_.camera, seq_.poses[i]);
    WaitForQueuedWork(*map_);
    const double integrate_ms = MsSince(t0);
    if (!stats.ok()) {
      std::fprintf(stderr, "%s: Integrate failed: %s\n", r->name.c_str(), stats.status().ToString().c_str());
      return false;
    }
    t0 = Clock::now();
    auto view = map_->Raycast(seq_.camera, seq_.poses[i], CastOptions(s_));
    const double raycast_ms = MsSince(t0);
    if (!view.ok()) {
      std::fprintf(stderr, "%s: Raycast failed: %s\n", r->name.c_str(), view.status().ToString().c_str());
      return false;
    }
    t0 = Clock::now();
    const size_t remeshed = map_->UpdateMesh();
    const double mesh_ms = MsSince(t0);
    // What a viewer then fetches: the blocks changed since the last delta.
    t0 = Clock::now();
    const MeshDelta delta = map_->MeshChangesSince(last_generation_);
    const double delta_ms = MsSince(t0);
    last_generation_ = delta.generation;
    if (MeasuredFrame(s_, i)) {
      r->integrate_ms.push_back(integrate_ms);
      r->raycast_ms.push_back(raycast_ms);
      r->mesh_ms.push_back(mesh_ms);
      r->delta_ms.push_back(delta_ms);
      r->blocks_touched += double(stats->blocks_touched);
      r->blocks_remeshed += double(remeshed);
      // Read after the timed stages: each has finished its work by now.
      double ki = 0, kr = 0, km = 0;
      if (s_.kernel_timing && ReadKernelTimes(*map_, &ki, &kr, &km)) {
        r->integrate_kernel_ms.push_back(ki);
        r->raycast_kernel_ms.push_back(kr);
        r->mesh_kernel_ms.push_back(km);
      }
    }
    if (KeptFrame(s_, i)) {
      r->kept_frames.push_back(i);
      r->kept_depth.push_back(std::move(view->depth));
      r->kept_color.push_back(std::move(view->color));
    }
    return true;
  }

  void Finish() override {
    result.num_blocks = map_->num_blocks();
    const size_t voxels_per_slot = size_t(kVoxelsPerBlock) * sizeof(Voxel);
    result.total_bytes = map_->voxel_bytes();
    result.bytes_per_block = voxels_per_slot;
    if constexpr (std::is_same<Map, TsdfMap>::value) {
      // The CPU map also keeps the ray-cast's copy of the distances (9^3
      // floats per block).
      result.total_bytes = map_->block_bytes();
      const size_t slots = map_->voxel_bytes() / voxels_per_slot;
      if (slots > 0) result.bytes_per_block = result.total_bytes / slots;
    }
    result.ran = true;
  }

 private:
  std::unique_ptr<Map> map_;
  uint64_t last_generation_ = 0;  // of the last mesh delta
  const Settings& s_;
  const Sequence& seq_;
};

// A content checksum of the CPU map's voxels and the kept ray-casts, so an
// optimisation of the map can be checked to change nothing (FNV-1a).
uint64_t Fnv(uint64_t h, const void* data, size_t n) {
  const auto* p = static_cast<const unsigned char*>(data);
  for (size_t i = 0; i < n; ++i) h = (h ^ p[i]) * 1099511628211ull;
  return h;
}

uint64_t MapChecksum(const TsdfMap& map) {
  uint64_t h = 1469598103934665603ull;
  for (const BlockIndex& b : map.BlockIndices()) {
    h = Fnv(h, &b, sizeof(b));
    h = Fnv(h, map.FindBlock(b), size_t(kVoxelsPerBlock) * sizeof(Voxel));
  }
  return h;
}

uint64_t MeshChecksum(const TsdfMap& map) {
  const TriangleMesh mesh = map.ExtractMesh();
  uint64_t h = 1469598103934665603ull;
  h = Fnv(h, mesh.vertices.data(), mesh.vertices.size() * sizeof(mesh.vertices[0]));
  h = Fnv(h, mesh.colors.data(), mesh.colors.size() * sizeof(mesh.colors[0]));
  return Fnv(h, mesh.triangles.data(), mesh.triangles.size() * sizeof(mesh.triangles[0]));
}

uint64_t ViewChecksum(const RunResult& r) {
  uint64_t h = 1469598103934665603ull;
  for (size_t k = 0; k < r.kept_depth.size(); ++k) {
    h = Fnv(h, r.kept_depth[k].data(), r.kept_depth[k].size() * sizeof(float));
    h = Fnv(h, r.kept_color[k].data(), r.kept_color[k].size() * sizeof(Rgb8));
  }
  return h;
}

// Raw dump of the kept ray-casts: count, then per frame width, height, depth
// (float) and colour (RGB8).
bool SaveRaycasts(const RunResult& r, const std::string& path) {
  std::ofstream out(path, std::ios::binary);
  const uint32_t n = uint32_t(r.kept_depth.size());
  out.write(reinterpret_cast<const char*>(&n), 4);
  for (size_t k = 0; k < n; ++k) {
    const int32_t wh[2] = {r.kept_depth[k].width(), r.kept_depth[k].height()};
    out.write(reinterpret_cast<const char*>(wh), 8);
    out.write(reinterpret_cast<const char*>(r.kept_depth[k].data()), std::streamsize(r.kept_depth[k].size() * 4));
    out.write(reinterpret_cast<const char*>(r.kept_color[k].data()), std::streamsize(r.kept_color[k].size() * 3));
  }
  return bool(out);
}

bool LoadRaycasts(const std::string& path, RunResult* r) {
  std::ifstream in(path, std::ios::binary);
  uint32_t n = 0;
  if (!in.read(reinterpret_cast<char*>(&n), 4)) return false;
  for (uint32_t k = 0; k < n; ++k) {
    int32_t wh[2];
    if (!in.read(reinterpret_cast<char*>(wh), 8) || wh[0] <= 0 || wh[1] <= 0 || wh[0] > 1 << 14 || wh[1] > 1 << 14) {
      return false;
    }
    DepthMap d(wh[0], wh[1]);
    ImageRgb c(wh[0], wh[1]);
    in.read(reinterpret_cast<char*>(d.data()), std::streamsize(d.size() * 4));
    in.read(reinterpret_cast<char*>(c.data()), std::streamsize(c.size() * 3));
    if (!in) return false;
    r->kept_depth.push_back(std::move(d));
    r->kept_color.push_back(std::move(c));
  }
  return true;
}

// ------------------------------------------------------------------ Open3D --

#if defined(TANDEM_BENCH_HAVE_OPEN3D)
namespace o3c = open3d::core;
namespace o3g = open3d::t::geometry;

class Open3dRunner : public Runner {
 public:
  Open3dRunner(const Settings& s, const Sequence& seq, int64_t block_count)
      : s_(s),
        seq_(seq),
        cpu_("CPU:0"),
        // Open3D's "efficient SLAM" voxel layout (12 bytes, like ours).
        grid_({"tsdf", "weight", "color"}, {o3c::Float32, o3c::UInt16, o3c::UInt16}, {{1}, {1}, {3}}, s.voxel_m,
              kBlockSize, block_count, cpu_),
        intrinsic_(std::vector<double>{seq.camera.fx, 0, seq.camera.cx, 0, seq.camera.fy, seq.camera.cy, 0, 0, 1},
                   {3, 3}, o3c::Float64, cpu_) {
    result.name = "open3d";
    result.has_mesh = false;
  }

  bool Step(int i) override {
    RunResult* r = &result;
    const int W = seq_.camera.width, H = seq_.camera.height;
    const float depth_scale = 1.0f, trunc_multiplier = 4.0f, weight_threshold = 1.0f;
    // Input conversion (not timed): float depth in metres, float colour 0..255.
    std::vector<float> rgb(size_t(W) * H * 3);
    const Rgb8* c = seq_.color[i].data();
    for (size_t p = 0; p < size_t(W) * H; ++p) {
      rgb[3 * p] = c[p].r;
      rgb[3 * p + 1] = c[p].g;
      rgb[3 * p + 2] = c[p].b;
    }
    const DepthMap& dm_in = seq_.depth[i];
    const o3g::Image depth(
        o3c::Tensor(std::vector<float>(dm_in.data(), dm_in.data() + dm_in.size()), {H, W, 1}, o3c::Float32, cpu_));
    const o3g::Image color(o3c::Tensor(rgb, {H, W, 3}, o3c::Float32, cpu_));
    const Eigen::Matrix4d T_cam_world = seq_.poses[i].inverse().matrix();
    std::vector<double> ext(16);
    for (int a = 0; a < 4; ++a) {
      for (int b = 0; b < 4; ++b) ext[4 * a + b] = T_cam_world(a, b);
    }
    const o3c::Tensor extrinsic(ext, {4, 4}, o3c::Float64, cpu_);

    auto t0 = Clock::now();
    const o3c::Tensor blocks =
        grid_.GetUniqueBlockCoordinates(depth, intrinsic_, extrinsic, depth_scale, s_.depth_max_m, trunc_multiplier);
    const double coords_ms = MsSince(t0);
    grid_.Integrate(blocks, depth, color, intrinsic_, extrinsic, depth_scale, s_.depth_max_m, trunc_multiplier);
    const double integrate_ms = MsSince(t0);
    t0 = Clock::now();
    o3g::TensorMap view = grid_.RayCast(blocks, intrinsic_, extrinsic, W, H, {"depth", "color"}, depth_scale, 0.05f,
                                        s_.depth_max_m, weight_threshold, trunc_multiplier);
    const double raycast_ms = MsSince(t0);
    if (MeasuredFrame(s_, i)) {
      r->integrate_ms.push_back(integrate_ms);
      r->block_coords_ms.push_back(coords_ms);
      r->raycast_ms.push_back(raycast_ms);
      r->blocks_touched += double(blocks.GetLength());
    }
    if (KeptFrame(s_, i)) {
      const o3c::Tensor d = view.at("depth").Contiguous();
      const o3c::Tensor col = view.at("color").To(o3c::Float32).Contiguous();
      DepthMap dm(W, H);
      std::memcpy(dm.data(), d.GetDataPtr<float>(), sizeof(float) * dm.size());
      ImageRgb cm(W, H);
      const float* cp = col.GetDataPtr<float>();
      // Open3D returns colour as stored (0..255 here), or 0..1 in some builds.
      float peak = 0;
      for (size_t p = 0; p < 3 * cm.size(); ++p) peak = std::max(peak, cp[p]);
      const float scale = peak <= 1.0f ? 255.0f : 1.0f;
      for (size_t p = 0; p < cm.size(); ++p) {
        auto q = [&](float v) { return uint8_t(std::lround(std::clamp(v * scale, 0.0f, 255.0f))); };
        cm.data()[p] = Rgb8{q(cp[3 * p]), q(cp[3 * p + 1]), q(cp[3 * p + 2])};
      }
      r->kept_frames.push_back(i);
      r->kept_depth.push_back(std::move(dm));
      r->kept_color.push_back(std::move(cm));
    }
    return true;
  }

  void Finish() override {
    result.num_blocks = size_t(grid_.GetHashMap().Size());
    result.bytes_per_block = size_t(kVoxelsPerBlock) * (4 + 2 + 6);
    result.total_bytes = size_t(grid_.GetHashMap().GetCapacity()) * result.bytes_per_block;  // preallocated
    result.ran = true;
  }

 private:
  const Settings& s_;
  const Sequence& seq_;
  o3c::Device cpu_;
  o3g::VoxelBlockGrid grid_;
  o3c::Tensor intrinsic_;
};
#endif

// ------------------------------------------------------------------ report --

struct CrossCheck {
  double median_abs_mm = 0, p90_abs_mm = 0, median_signed_mm = 0;  // signed: a - b
  double both = 0, only_a = 0, only_b = 0;  // fractions of pixels
  double median_color = 0;                  // median of the per-pixel max channel difference
};

// Compares the kept ray-casts of a and b (the same frames).
CrossCheck Compare(const RunResult& a, const RunResult& b) {
  CrossCheck c;
  std::vector<double> diff, signed_diff, cdiff;
  double pixels = 0, only_a = 0, only_b = 0;
  for (size_t k = 0; k < a.kept_depth.size() && k < b.kept_depth.size(); ++k) {
    const DepthMap& da = a.kept_depth[k];
    const DepthMap& db = b.kept_depth[k];
    for (size_t p = 0; p < da.size(); ++p) {
      const float x = da.data()[p], y = db.data()[p];
      const bool ha = x > 0 && std::isfinite(x), hb = y > 0 && std::isfinite(y);
      pixels += 1;
      if (ha && hb) {
        diff.push_back(std::abs(double(x) - double(y)) * 1000.0);
        signed_diff.push_back((double(x) - double(y)) * 1000.0);
        if (!a.kept_color[k].empty() && !b.kept_color[k].empty()) {
          const Rgb8 u = a.kept_color[k].data()[p], v = b.kept_color[k].data()[p];
          cdiff.push_back(std::max({std::abs(u.r - v.r), std::abs(u.g - v.g), std::abs(u.b - v.b)}));
        }
      } else if (ha) {
        only_a += 1;
      } else if (hb) {
        only_b += 1;
      }
    }
  }
  if (pixels == 0) return c;
  c.both = double(diff.size()) / pixels;
  c.only_a = only_a / pixels;
  c.only_b = only_b / pixels;
  if (!diff.empty()) {
    std::sort(diff.begin(), diff.end());
    c.median_abs_mm = diff[diff.size() / 2];
    c.p90_abs_mm = diff[diff.size() * 9 / 10];
    std::nth_element(signed_diff.begin(), signed_diff.begin() + signed_diff.size() / 2, signed_diff.end());
    c.median_signed_mm = signed_diff[signed_diff.size() / 2];
  }
  if (!cdiff.empty()) {
    std::nth_element(cdiff.begin(), cdiff.begin() + cdiff.size() / 2, cdiff.end());
    c.median_color = cdiff[cdiff.size() / 2];
  }
  return c;
}

// The same ray-cast compared with the rendered (ground-truth) depth.
CrossCheck CompareWithTruth(const RunResult& a, const Sequence& seq) {
  RunResult truth;
  for (int i : a.kept_frames) {
    truth.kept_depth.push_back(seq.depth[i]);
    truth.kept_color.push_back(seq.color[i]);
  }
  return Compare(a, truth);
}

void PrintRow(const char* label, const RunResult& r, const std::vector<double> RunResult::*field) {
  const Summary s = Summarise(r.*field);
  std::printf("  %-22s %-10s %10.2f %10.2f\n", label, r.name.c_str(), s.median, s.mean);
}

void PrintTable(const std::vector<const RunResult*>& runs, const Settings& s) {
  std::printf("\nper-frame times (ms, %d frames after %d warm-up)\n", int(runs.front()->integrate_ms.size()),
              s.frames <= s.warmup ? 0 : s.warmup);
  std::printf("  %-22s %-10s %10s %10s\n", "stage", "map", "median", "mean");
  for (const RunResult* r : runs) PrintRow("integrate", *r, &RunResult::integrate_ms);
  for (const RunResult* r : runs) {
    if (!r->block_coords_ms.empty()) PrintRow("  of which block coords", *r, &RunResult::block_coords_ms);
  }
  for (const RunResult* r : runs) PrintRow("ray-cast depth+colour", *r, &RunResult::raycast_ms);
  for (const RunResult* r : runs) {
    if (r->has_mesh) PrintRow("incremental mesh", *r, &RunResult::mesh_ms);
  }
  for (const RunResult* r : runs) {
    if (r->has_mesh && !r->delta_ms.empty()) PrintRow("MeshChangesSince", *r, &RunResult::delta_ms);
  }
  std::printf("  (integrate: one frame fused, CUDA stream drained; ray-cast: depth + colour at the frame's pose, on the\n"
              "   host; incremental mesh: UpdateMesh after that frame = marching cubes of the blocks it changed, one\n"
              "   keyframe's worth, into the host mesh store (CUDA: one chunk, block meshes are views into it);\n"
              "   MeshChangesSince: then the delta since the previous frame's, copied out as per-block meshes)\n");

  // Wall-clock to host against the kernels alone (CUDA events), per stage.
  bool any_kernel_times = false;
  for (const RunResult* r : runs) any_kernel_times = any_kernel_times || !r->integrate_kernel_ms.empty();
  if (any_kernel_times) {
    std::printf("\nCUDA stages: wall-clock to host results vs device time of the kernels alone (ms)\n");
    std::printf("  %-22s %-10s %11s %11s %11s   %11s %11s %11s\n", "stage", "map", "wall med", "kernel med",
                "host med", "wall mean", "kernel mean", "host mean");
    auto row = [](const char* label, const RunResult& r, const std::vector<double>& wall,
                  const std::vector<double>& kernel) {
      if (kernel.size() != wall.size() || kernel.empty()) return;
      std::vector<double> host(wall.size());
      for (size_t i = 0; i < wall.size(); ++i) host[i] = wall[i] - kernel[i];
      const Summary w = Summarise(wall), k = Summarise(kernel), h = Summarise(host);
      std::printf("  %-22s %-10s %11.3f %11.3f %11.3f   %11.3f %11.3f %11.3f\n", label, r.name.c_str(), w.median,
                  k.median, h.median, w.mean, k.mean, h.mean);
    };
    for (const RunResult* r : runs) {
      row("integrate", *r, r->integrate_ms, r->integrate_kernel_ms);
      row("ray-cast depth+colour", *r, r->raycast_ms, r->raycast_kernel_ms);
      row("incremental mesh", *r, r->mesh_ms, r->mesh_kernel_ms);
    }
    std::printf("  (wall: the times above, until the results are on the host; kernel: CUDA events on the map's\n"
                "   stream around its kernel launches only, summed over a call's kernel runs (gaps between an event\n"
                "   and a launch on an idle GPU included); host = wall - kernel: host work, waits, launches and\n"
                "   host<->device copies, per frame)\n");
  }

  std::printf("\nblocks and memory (after %d frames)\n", s.frames);
  std::printf("  %-10s %10s %14s %14s %12s %14s %14s\n", "map", "blocks", "touched/frame", "blocks/s integ",
              "B/block", "block MiB", "remeshed/frame");
  for (const RunResult* r : runs) {
    const double frames = double(std::max<size_t>(1, r->integrate_ms.size()));
    const double integrate_s = std::accumulate(r->integrate_ms.begin(), r->integrate_ms.end(), 0.0) / 1000.0;
    char remeshed[32] = "-";
    if (r->has_mesh) std::snprintf(remeshed, sizeof(remeshed), "%.0f", r->blocks_remeshed / frames);
    std::printf("  %-10s %10zu %14.0f %14.3g %12zu %14.1f %14s\n", r->name.c_str(), r->num_blocks,
                r->blocks_touched / frames, integrate_s > 0 ? r->blocks_touched / integrate_s : 0.0,
                r->bytes_per_block, double(r->total_bytes) / (1024.0 * 1024.0), remeshed);
  }
}

void PrintRatios(const RunResult& base, const RunResult& other, const char* what) {
  auto ratio = [](const std::vector<double>& num, const std::vector<double>& den) {
    const Summary a = Summarise(num), b = Summarise(den);
    return std::pair<double, double>(b.median > 0 ? a.median / b.median : 0, b.mean > 0 ? a.mean / b.mean : 0);
  };
  const auto integ = ratio(other.integrate_ms, base.integrate_ms);
  const auto cast = ratio(other.raycast_ms, base.raycast_ms);
  std::printf("\n%s (median / mean time ratio; > 1 means %s is faster)\n", what, base.name.c_str());
  std::printf("  integrate  %6.2fx / %6.2fx\n", integ.first, integ.second);
  std::printf("  ray-cast   %6.2fx / %6.2fx\n", cast.first, cast.second);
  if (base.has_mesh && other.has_mesh) {
    const auto mesh = ratio(other.mesh_ms, base.mesh_ms);
    std::printf("  mesh       %6.2fx / %6.2fx\n", mesh.first, mesh.second);
  }
}

void PrintCheck(const char* label, const CrossCheck& c, const char* a, const char* b) {
  std::printf("  %-26s |depth diff| median %6.2f mm, p90 %6.2f mm (signed median %+.2f mm); both hit %5.1f%%,"
              " only %s %4.1f%%, only %s %4.1f%%; colour diff median %.0f\n",
              label, c.median_abs_mm, c.p90_abs_mm, c.median_signed_mm, 100 * c.both, a, 100 * c.only_a, b,
              100 * c.only_b, c.median_color);
}

int Usage(const std::string& message) {
  std::fprintf(stderr,
               "error: %s\nusage: tandem_bench_tsdf [--frames N] [--warmup N] [--width W] [--height H] [--threads N]\n"
               "                         [--voxel M] [--depth-max M] [--seed N] [--no-open3d] [--cuda-only]\n"
               "                         [--no-kernel-timing] [--save-raycasts FILE] [--compare-raycasts FILE]\n",
               message.c_str());
  return 2;
}

}  // namespace

int main(int argc, char** argv) {
  Settings s;
  for (int i = 1; i < argc; ++i) {
    const std::string flag = argv[i];
    if (flag == "--no-open3d") {
      s.open3d = false;
      continue;
    }
    if (flag == "--cuda-only") {
      s.cuda_only = true;
      continue;
    }
    if (flag == "--no-kernel-timing") {
      s.kernel_timing = false;
      continue;
    }
    if (i + 1 >= argc) return Usage("missing value after " + flag);
    if (flag == "--save-raycasts" || flag == "--compare-raycasts") {
      (flag == "--save-raycasts" ? s.save_path : s.compare_path) = argv[++i];
      continue;
    }
    const char* text = argv[++i];
    char* end = nullptr;
    const double value = std::strtod(text, &end);
    if (*end != '\0' || !std::isfinite(value)) return Usage("bad value for " + flag);
    const bool integral = value == std::floor(value);
    if (flag == "--frames" && integral && value >= 1) {
      s.frames = int(value);
    } else if (flag == "--warmup" && integral && value >= 0) {
      s.warmup = int(value);
    } else if (flag == "--width" && integral && value >= 16) {
      s.width = int(value);
    } else if (flag == "--height" && integral && value >= 16) {
      s.height = int(value);
    } else if (flag == "--threads" && integral && value >= 0) {
      s.threads = int(value);
    } else if (flag == "--voxel" && value > 0) {
      s.voxel_m = float(value);
    } else if (flag == "--depth-max" && value > 0.1) {
      s.depth_max_m = float(value);
    } else if (flag == "--seed" && integral && value >= 0) {
      s.seed = uint64_t(value);
    } else {
      return Usage("unknown flag or bad value: " + flag + " " + text);
    }
  }

  Sequence seq;
  const auto render_start = Clock::now();
#if defined(TANDEM_BENCH_HAVE_RENDER)
  std::string error;
  if (!RenderSequence(s, &seq, &error)) return Usage("rendering failed: " + error);
#else
  AnalyticSequence(s, &seq);
#endif
  const double render_ms = MsSince(render_start);
  (void)&AnalyticSequence;

  const int threads = s.threads > 0 ? s.threads : int(std::max(1u, std::thread::hardware_concurrency()));
  std::printf("tandem_bench_tsdf: %u hardware threads, using %d\n", std::thread::hardware_concurrency(), threads);
  std::printf("frames: %d at %dx%d (fx %.1f), %s; made in %.1f s (not timed)\n", s.frames, seq.camera.width,
              seq.camera.height, seq.camera.fx, seq.source.c_str(), render_ms / 1000.0);
  std::printf("map: voxel %.3g m, %d^3 blocks, truncation %.3g m, max weight 64, depth %.2f..%.2f m\n", s.voxel_m,
              kBlockSize, 4 * s.voxel_m, 0.05, s.depth_max_m);

  std::vector<std::unique_ptr<Runner>> runners;
  OursRunner<TsdfMap>* cpu_runner = nullptr;
  if (!s.cuda_only) {
    auto map = TsdfMap::Create(MapOptions(s));
    if (!map.ok()) return Usage(map.status().ToString());
    runners.push_back(std::make_unique<OursRunner<TsdfMap>>("ours-cpu", std::move(*map), s, seq));
    cpu_runner = static_cast<OursRunner<TsdfMap>*>(runners.back().get());
  }
  Runner* o3d_runner = nullptr;
#if defined(TANDEM_BENCH_HAVE_OPEN3D)
  if (s.open3d && !s.cuda_only) {
    // Open3D 0.16 sizes its loops by omp_get_max_threads() only where
    // OMP_NUM_THREADS (or OMP_DYNAMIC) is set, and by the machine's
    // physical cores otherwise: set both, so it runs as many threads as ours.
    setenv("OMP_NUM_THREADS", std::to_string(threads).c_str(), 1);
    omp_set_num_threads(threads);
    // Its ray-cast logs every reallocation of its range-map buffer.
    open3d::utility::SetVerbosityLevel(open3d::utility::VerbosityLevel::Error);
    // Its hash map is allocated up front (6 KiB a block) and must not fill.
    const int64_t block_count = std::min<int64_t>(4000000, 40000 + 2000 * int64_t(s.frames));
    std::printf("open3d: VoxelBlockGrid 0.16 (CPU, tsdf f32 / weight u16 / colour u16), block_count %lld, "
                "trunc_voxel_multiplier 4, depth_scale 1 (float depth), weight_threshold 1, %d OpenMP threads\n",
                static_cast<long long>(block_count), threads);
    runners.push_back(std::make_unique<Open3dRunner>(s, seq, block_count));
    o3d_runner = runners.back().get();
  }
#else
  if (s.open3d && !s.cuda_only) std::printf("open3d: not found at build time; the comparison is skipped\n");
#endif
  Runner* gpu_runner = nullptr;
#if defined(TANDEM_BENCH_HAVE_CUDA)
  if (CudaTsdfAvailable()) {
    auto map = CudaTsdfMap::Create(MapOptions(s), CudaTsdfConfig{});
    if (!map.ok()) {
      std::printf("ours-cuda: cannot create the map: %s\n", map.status().ToString().c_str());
    } else {
      runners.push_back(std::make_unique<OursRunner<CudaTsdfMap>>("ours-cuda", std::move(*map), s, seq));
      gpu_runner = runners.back().get();
    }
  } else {
    std::printf("ours-cuda: built, but no usable GPU; skipped\n");
  }
#else
  std::printf("ours-cuda: not built (no CUDA); skipped\n");
#endif

  for (int i = 0; i < s.frames; ++i) {
    for (auto& runner : runners) {
      if (!runner->Step(i)) return 1;
    }
  }
  std::vector<const RunResult*> runs;
  for (auto& runner : runners) {
    runner->Finish();
    runs.push_back(&runner->result);
  }
  RunResult empty;
  const RunResult& cpu = cpu_runner ? cpu_runner->result : empty;
  const RunResult& o3d = o3d_runner ? o3d_runner->result : empty;
  const RunResult& gpu = gpu_runner ? gpu_runner->result : empty;
  if (cpu_runner) {
    std::printf("ours-cpu checksums: map %016llx, mesh %016llx, ray-casts %016llx\n",
                static_cast<unsigned long long>(MapChecksum(cpu_runner->map())),
                static_cast<unsigned long long>(MeshChecksum(cpu_runner->map())),
                static_cast<unsigned long long>(ViewChecksum(cpu)));
  }

  if (runs.empty()) return Usage("nothing to run");
  PrintTable(runs, s);
  if (cpu.ran && o3d.ran) PrintRatios(cpu, o3d, "open3d / ours-cpu");
  if (cpu.ran && gpu.ran) PrintRatios(gpu, cpu, "ours-cpu / ours-cuda");

  std::printf("\ncross-check of the ray-cast depth (%zu frames kept of the measured ones)\n",
              runs.front()->kept_frames.size());
  for (const RunResult* r : runs) {
    const std::string label = r->name + " vs rendered";
    PrintCheck(label.c_str(), CompareWithTruth(*r, seq), r->name.c_str(), "rendered");
  }
  if (cpu.ran && o3d.ran) PrintCheck("ours-cpu vs open3d", Compare(cpu, o3d), "ours", "open3d");
  if (cpu.ran && gpu.ran) PrintCheck("ours-cpu vs ours-cuda", Compare(cpu, gpu), "cpu", "cuda");
  if (cpu.ran && !s.save_path.empty()) {
    if (!SaveRaycasts(cpu, s.save_path)) return Usage("cannot write " + s.save_path);
    std::printf("  saved ours-cpu ray-casts to %s\n", s.save_path.c_str());
  }
  if (cpu.ran && !s.compare_path.empty()) {
    RunResult saved;
    if (!LoadRaycasts(s.compare_path, &saved) || saved.kept_depth.size() != cpu.kept_depth.size()) {
      return Usage("cannot read " + s.compare_path + " (or it holds other frames)");
    }
    size_t pixels = 0, same_depth = 0, same_color = 0;
    double max_mm = 0;
    for (size_t k = 0; k < saved.kept_depth.size(); ++k) {
      for (size_t p = 0; p < saved.kept_depth[k].size(); ++p) {
        const float a = cpu.kept_depth[k].data()[p], b = saved.kept_depth[k].data()[p];
        const Rgb8 u = cpu.kept_color[k].data()[p], v = saved.kept_color[k].data()[p];
        ++pixels;
        same_depth += a == b;
        same_color += u.r == v.r && u.g == v.g && u.b == v.b;
        max_mm = std::max(max_mm, 1000.0 * std::abs(double(a) - double(b)));
      }
    }
    PrintCheck("ours-cpu vs saved", Compare(cpu, saved), "now", "saved");
    std::printf("  %-26s identical depth %.4f%%, identical colour %.4f%% of pixels; max |depth diff| %.3f mm\n", "",
                100.0 * double(same_depth) / double(pixels), 100.0 * double(same_color) / double(pixels), max_mm);
  }
  return 0;
}
