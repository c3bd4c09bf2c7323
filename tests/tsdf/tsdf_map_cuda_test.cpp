// The CUDA map against the CPU reference on the same inputs: blocks, voxels,
// ray-casts and block meshes agree (also over repeated calls that reuse the
// map's buffers); map files round-trip through ToCpu / FromCpu; budget,
// capacity errors, bad inputs; two maps on two streams; kernel timing.
#include "tandem/tsdf/tsdf_map_cuda.h"

#include <cmath>
#include <cstring>
#include <iostream>
#include <iterator>
#include <set>
#include <thread>

#include <gtest/gtest.h>

#include "tandem/cuda/cuda_utils.h"
#include "sphere_scene.h"
#include "test_utils.h"

namespace tandem::tsdf {
namespace {

using Vec3f = Eigen::Vector3f;
using namespace tandem::tsdf::test_scene;

// A colour pattern that differs per view, so colour averaging is exercised.
ImageRgb ViewColour(int view) {
  ImageRgb c(kCam.width, kCam.height);
  for (int v = 0; v < kCam.height; ++v) {
    for (int u = 0; u < kCam.width; ++u) c(u, v) = Rgb8{uint8_t(u + 37 * view), uint8_t(2 * v), uint8_t(17 * view)};
  }
  return c;
}

// ---- Helpers. ----

class CudaTsdfMapTest : public ::testing::Test {
 protected:
  void SetUp() override {
    if (!CudaTsdfAvailable()) GTEST_SKIP() << "no usable CUDA device: the CUDA map is compiled here, not run";
  }
};

std::unique_ptr<CudaTsdfMap> MakeGpu(const TsdfOptions& o = {}, const CudaTsdfConfig& c = {}) {
  auto m = CudaTsdfMap::Create(o, c);
  EXPECT_TRUE(m.ok()) << m.status().ToString();
  return m.ok() ? std::move(*m) : nullptr;
}

std::unique_ptr<TsdfMap> MakeCpu(const TsdfOptions& o = {}) {
  auto m = TsdfMap::Create(o);
  EXPECT_TRUE(m.ok()) << m.status().ToString();
  return std::move(*m);
}

// Fuses views [first, last) with colour into both maps; per-frame stats must agree.
void FuseBoth(TsdfMap* cpu, CudaTsdfMap* gpu, size_t first = 0, size_t last = 14) {
  const auto views = SphereViews();
  for (size_t i = first; i < last && i < views.size(); ++i) {
    const DepthMap d = SphereDepth(kCam, views[i], kCentre, kRadius);
    const ImageRgb c = ViewColour(int(i));
    auto a = cpu->Integrate(d, &c, kCam, views[i]);
    auto b = gpu->Integrate(d, &c, kCam, views[i]);
    ASSERT_TRUE(a.ok()) << a.status().ToString();
    ASSERT_TRUE(b.ok()) << b.status().ToString();
    EXPECT_EQ(a->blocks_touched, b->blocks_touched) << "view " << i;
    EXPECT_EQ(a->blocks_allocated, b->blocks_allocated) << "view " << i;
  }
}

struct MapDiff {
  size_t only_a = 0, only_b = 0, common = 0;
  size_t sdf_off = 0, weight_off = 0, colour_off = 0, bit_equal_blocks = 0;
  float max_sdf_diff = 0;
};

MapDiff Compare(const TsdfMap& a, const TsdfMap& b) {
  MapDiff d;
  const auto ia = a.BlockIndices(), ib = b.BlockIndices();
  const std::set<BlockIndex> sb(ib.begin(), ib.end());
  for (const BlockIndex& i : ia) {
    if (!sb.count(i)) {
      ++d.only_a;
      continue;
    }
    ++d.common;
    const Voxel* va = a.FindBlock(i);
    const Voxel* vb = b.FindBlock(i);
    if (std::memcmp(va, vb, kVoxelsPerBlock * sizeof(Voxel)) == 0) ++d.bit_equal_blocks;
    for (int k = 0; k < kVoxelsPerBlock; ++k) {
      const float diff = std::abs(va[k].sdf - vb[k].sdf);
      d.max_sdf_diff = std::max(d.max_sdf_diff, diff);
      d.sdf_off += diff > 1e-4f;
      d.weight_off += va[k].weight != vb[k].weight;
      d.colour_off += std::abs(va[k].r - vb[k].r) > 1 || std::abs(va[k].g - vb[k].g) > 1 || std::abs(va[k].b - vb[k].b) > 1;
    }
  }
  d.only_b = ib.size() - d.common;
  return d;
}

// One block's CPU and CUDA meshes agree: the same triangles, a colour per
// vertex, every vertex within 10 um (float rounding).
bool SameBlockMesh(const TriangleMesh& x, const TriangleMesh& y) {
  bool same = x.vertices.size() == y.vertices.size() && x.triangles == y.triangles &&
              y.colors.size() == y.vertices.size();
  for (size_t v = 0; same && v < x.vertices.size(); ++v) same = (x.vertices[v] - y.vertices[v]).norm() < 1e-5f;
  return same;
}

// The CPU and CUDA maps' changes since each of `generations`: the same
// blocks and versions, and the same meshes in all but 0.5 % of the blocks
// (as MeshesMatchCpuIncludingVersions: float rounding may move a crossing
// in a handful of blocks).
void ExpectChangesMatch(const TsdfMap& cpu, const CudaTsdfMap& gpu, const std::vector<uint64_t>& generations) {
  for (uint64_t since : generations) {
    const MeshDelta a = cpu.MeshChangesSince(since), b = gpu.MeshChangesSince(since);
    ASSERT_EQ(a.generation, b.generation);
    ASSERT_EQ(a.blocks.size(), b.blocks.size()) << "since " << since;
    size_t identical = 0;
    for (size_t k = 0; k < a.blocks.size(); ++k) {
      ASSERT_EQ(a.blocks[k].index, b.blocks[k].index);
      EXPECT_EQ(a.blocks[k].version, b.blocks[k].version);
      identical += SameBlockMesh(a.blocks[k].mesh, b.blocks[k].mesh);
    }
    EXPECT_GE(identical * 1000, a.blocks.size() * 995) << "since " << since;
  }
}

std::unique_ptr<TsdfMap> Download(const CudaTsdfMap& gpu) {
  auto m = gpu.ToCpu();
  EXPECT_TRUE(m.ok()) << m.status().ToString();
  return m.ok() ? std::move(*m) : nullptr;
}

void ExpectSameVoxels(const TsdfMap& a, const TsdfMap& b) {
  const MapDiff d = Compare(a, b);
  std::cout << "blocks: " << d.common << " common (" << d.bit_equal_blocks << " bit-equal), " << d.only_a << " / "
            << d.only_b << " only in one; max |sdf diff| " << d.max_sdf_diff << "\n";
  EXPECT_EQ(d.only_a, 0u);
  EXPECT_EQ(d.only_b, 0u);
  EXPECT_EQ(d.sdf_off, 0u);
  EXPECT_EQ(d.weight_off, 0u);
  EXPECT_EQ(d.colour_off, 0u);
}

// ---- Tests. ----

TEST_F(CudaTsdfMapTest, SameBlocksAndVoxelsAsCpu) {
  auto cpu = MakeCpu();
  auto gpu = MakeGpu();
  ASSERT_TRUE(gpu);
  FuseBoth(cpu.get(), gpu.get());
  EXPECT_EQ(gpu->num_blocks(), cpu->num_blocks());
  EXPECT_EQ(gpu->voxel_bytes(), cpu->voxel_bytes());
  EXPECT_GT(gpu->num_blocks(), 100u);
  auto back = Download(*gpu);
  ASSERT_TRUE(back);
  ExpectSameVoxels(*cpu, *back);
}

TEST_F(CudaTsdfMapTest, TouchedSetGrowsWhenAFrameOverflowsIt) {
  CudaTsdfConfig c;
  c.touched_capacity = 16;  // a view touches ~300 blocks: collected again after growing
  auto cpu = MakeCpu();
  auto gpu = MakeGpu({}, c);
  ASSERT_TRUE(gpu);
  FuseBoth(cpu.get(), gpu.get(), 0, 3);
  auto back = Download(*gpu);
  ASSERT_TRUE(back);
  ExpectSameVoxels(*cpu, *back);
}

TEST_F(CudaTsdfMapTest, RaycastAgreesWithCpu) {
  auto cpu = MakeCpu();
  auto gpu = MakeGpu();
  ASSERT_TRUE(gpu);
  FuseBoth(cpu.get(), gpu.get());
  RaycastOptions ro;
  ro.compute_normals = true;
  for (const SE3& T : {SphereViews()[3], LookAt(Vec3(0.9, -0.7, 0.4), kCentre)}) {
    auto a = cpu->Raycast(kCam, T, ro);
    auto b = gpu->Raycast(kCam, T, ro);
    ASSERT_TRUE(a.ok() && b.ok()) << b.status().ToString();
    size_t close = 0, hits = 0, colour_close = 0, normal_close = 0, both = 0;
    const size_t n = a->depth.size();
    for (size_t i = 0; i < n; ++i) {
      const float da = a->depth.data()[i], db = b->depth.data()[i];
      close += std::abs(da - db) <= 1e-4f;
      hits += da > 0;
      if (da > 0 && db > 0) {
        ++both;
        const Rgb8 ca = a->color.data()[i], cb = b->color.data()[i];
        colour_close += std::abs(ca.r - cb.r) <= 1 && std::abs(ca.g - cb.g) <= 1 && std::abs(ca.b - cb.b) <= 1;
        normal_close += a->normals_world.data()[i].dot(b->normals_world.data()[i]) > 0.999f ||
                        (a->normals_world.data()[i].isZero() && b->normals_world.data()[i].isZero());
      }
    }
    std::cout << "ray-cast: " << close << " of " << n << " pixels within 0.1 mm (" << hits << " hits)\n";
    EXPECT_GT(hits, 1000u);
    EXPECT_GE(close, n * 99 / 100);
    EXPECT_GE(colour_close, both * 99 / 100);
    EXPECT_GE(normal_close, both * 99 / 100);
  }
}

TEST_F(CudaTsdfMapTest, MeshesMatchCpuIncludingVersions) {
  auto cpu = MakeCpu();
  auto gpu = MakeGpu();
  ASSERT_TRUE(gpu);
  FuseBoth(cpu.get(), gpu.get(), 0, 1);
  EXPECT_EQ(gpu->UpdateMesh(), cpu->UpdateMesh());
  ASSERT_TRUE(gpu->last_error().ok()) << gpu->last_error().ToString();
  const uint64_t g1 = gpu->generation();
  EXPECT_EQ(g1, cpu->generation());
  EXPECT_EQ(gpu->UpdateMesh(), 0u);  // nothing changed
  FuseBoth(cpu.get(), gpu.get(), 6, 7);
  EXPECT_EQ(gpu->UpdateMesh(), cpu->UpdateMesh());

  auto compare = [](const MeshDelta& a, const MeshDelta& b) {
    EXPECT_EQ(a.generation, b.generation);
    ASSERT_EQ(a.blocks.size(), b.blocks.size());
    size_t identical = 0, tri_a = 0, tri_b = 0;
    for (size_t i = 0; i < a.blocks.size(); ++i) {
      const BlockMesh& x = a.blocks[i];
      const BlockMesh& y = b.blocks[i];
      ASSERT_EQ(x.index, y.index);
      EXPECT_EQ(x.version, y.version);
      tri_a += x.mesh.triangles.size();
      tri_b += y.mesh.triangles.size();
      identical += SameBlockMesh(x.mesh, y.mesh);
    }
    std::cout << "meshes: " << identical << " of " << a.blocks.size() << " blocks identical; triangles " << tri_a
              << " (cpu) vs " << tri_b << " (cuda)\n";
    EXPECT_GE(identical * 1000, a.blocks.size() * 995);
    EXPECT_LE(std::abs(double(tri_a) - double(tri_b)), 0.005 * double(tri_a));
  };
  compare(cpu->MeshChangesSince(0), gpu->MeshChangesSince(0));
  compare(cpu->MeshChangesSince(g1), gpu->MeshChangesSince(g1));
  EXPECT_LT(gpu->MeshChangesSince(g1).blocks.size(), gpu->MeshChangesSince(0).blocks.size());

  // The whole sphere: closed, and as many triangles as the CPU's.
  FuseBoth(cpu.get(), gpu.get(), 1, 14);
  cpu->UpdateMesh();
  gpu->UpdateMesh();
  compare(cpu->MeshChangesSince(0), gpu->MeshChangesSince(0));
  const TriangleMesh mesh = gpu->ExtractMesh();
  EXPECT_TRUE(mesh.Validate().ok());
  EXPECT_GT(mesh.triangles.size(), 1000u);
  EXPECT_EQ(mesh.vertices.size(), cpu->ExtractMesh().vertices.size());
}

// UpdateMesh after every frame: the CUDA map's block meshes are views into
// one chunk per UpdateMesh (mostly re-meshed chunks are compacted into owned
// meshes), so the store mixes many chunks and owned meshes. Every delta and
// the exported mesh must still match the CPU's, versions included.
TEST_F(CudaTsdfMapTest, PerFrameMeshDeltasMatchCpu) {
  auto cpu = MakeCpu();
  auto gpu = MakeGpu();
  ASSERT_TRUE(gpu);
  std::vector<uint64_t> generations = {0};
  const size_t num_views = SphereViews().size();
  for (size_t round = 0; round < 2; ++round) {
    for (size_t i = 0; i < num_views; ++i) {
      FuseBoth(cpu.get(), gpu.get(), i, i + 1);
      ASSERT_EQ(gpu->UpdateMesh(), cpu->UpdateMesh()) << "round " << round << " view " << i;
      ASSERT_TRUE(gpu->last_error().ok()) << gpu->last_error().ToString();
      ASSERT_EQ(gpu->generation(), cpu->generation());
      generations.push_back(gpu->generation());
    }
  }
  ExpectChangesMatch(*cpu, *gpu, generations);
  const TriangleMesh mc = cpu->ExtractMesh(), mg = gpu->ExtractMesh();
  EXPECT_TRUE(mg.Validate().ok());
  EXPECT_GT(mg.triangles.size(), 1000u);
  EXPECT_LE(std::abs(double(mc.triangles.size()) - double(mg.triangles.size())), 0.005 * double(mc.triangles.size()));
}

// The host-result ray-cast reuses grow-only device and pinned buffers
// (depth, colour and normals packed in one). Casts at changing sizes and
// with changing outputs, interleaved with integration and meshing, must
// each match the CPU's and repeat bit for bit.
TEST_F(CudaTsdfMapTest, RepeatedRaycastsAtDifferentSizesMatchCpu) {
  auto cpu = MakeCpu();
  auto gpu = MakeGpu();
  ASSERT_TRUE(gpu);
  FuseBoth(cpu.get(), gpu.get(), 0, 7);
  const SE3 pose = SphereViews()[3];
  auto first = gpu->Raycast(kCam, pose, {});
  ASSERT_TRUE(first.ok()) << first.status().ToString();
  struct Cast {
    PinholeCamera camera;
    bool color, normals;
  };
  const Cast casts[] = {{kCam, true, true},
                        {kCam.Resized(2 * kCam.width, 2 * kCam.height), true, false},  // grows
                        {kCam.Resized(kCam.width / 2, kCam.height / 2), false, true},  // smaller in larger buffers
                        {kCam.Resized(3 * kCam.width / 2, kCam.height), true, true},
                        {kCam, false, false},
                        {kCam, true, false}};
  for (int round = 0; round < 2; ++round) {
    for (size_t k = 0; k < std::size(casts); ++k) {
      const Cast& c = casts[k];
      RaycastOptions ro;
      ro.compute_color = c.color;
      ro.compute_normals = c.normals;
      auto a = cpu->Raycast(c.camera, pose, ro);
      auto b = gpu->Raycast(c.camera, pose, ro);
      ASSERT_TRUE(a.ok() && b.ok()) << b.status().ToString();
      const size_t n = size_t(c.camera.width) * size_t(c.camera.height);
      ASSERT_EQ(b->depth.width(), c.camera.width);
      ASSERT_EQ(b->depth.height(), c.camera.height);
      ASSERT_EQ(b->color.size(), c.color ? n : 0u);
      ASSERT_EQ(b->normals_world.size(), c.normals ? n : 0u);
      size_t close = 0, hits = 0, colour_close = 0, normal_close = 0, both = 0;
      for (size_t i = 0; i < n; ++i) {
        const float da = a->depth.data()[i], db = b->depth.data()[i];
        close += std::abs(da - db) <= 1e-4f;
        hits += db > 0;
        if (da > 0 && db > 0) {
          ++both;
          if (c.color) {
            const Rgb8 ca = a->color.data()[i], cb = b->color.data()[i];
            colour_close += std::abs(ca.r - cb.r) <= 1 && std::abs(ca.g - cb.g) <= 1 && std::abs(ca.b - cb.b) <= 1;
          }
          if (c.normals) {
            normal_close += a->normals_world.data()[i].dot(b->normals_world.data()[i]) > 0.999f ||
                            (a->normals_world.data()[i].isZero() && b->normals_world.data()[i].isZero());
          }
        }
      }
      EXPECT_GT(hits, n / 20) << "cast " << k;
      EXPECT_GE(close, n * 99 / 100) << "cast " << k;
      if (c.color) {
        EXPECT_GE(colour_close, both * 99 / 100) << "cast " << k;
      }
      if (c.normals) {
        EXPECT_GE(normal_close, both * 99 / 100) << "cast " << k;
      }
      // Pixels without a hit are zero in every output, as on the CPU.
      for (size_t i = 0; i < n; ++i) {
        if (b->depth.data()[i] > 0) continue;
        if (c.color) {
          const Rgb8 cb = b->color.data()[i];
          ASSERT_TRUE(cb.r == 0 && cb.g == 0 && cb.b == 0) << "cast " << k << " pixel " << i;
        }
        if (c.normals) {
          ASSERT_TRUE(b->normals_world.data()[i].isZero()) << "cast " << k << " pixel " << i;
        }
      }
    }
    // The same cast as the first, after all those: bit-equal.
    auto again = gpu->Raycast(kCam, pose, {});
    ASSERT_TRUE(again.ok());
    EXPECT_EQ(std::memcmp(again->depth.data(), first->depth.data(), first->depth.size() * sizeof(float)), 0);
    EXPECT_EQ(std::memcmp(static_cast<const void*>(again->color.data()), static_cast<const void*>(first->color.data()),
                          first->color.size() * sizeof(Rgb8)),
              0);
    // Meshing in between (it uploads the slot keys the tile pass reads too).
    EXPECT_EQ(gpu->UpdateMesh(), cpu->UpdateMesh());
    ASSERT_TRUE(gpu->last_error().ok()) << gpu->last_error().ToString();
  }
  // New blocks since the first cast (the tile pass sees their keys), then
  // the CPU's cast again.
  FuseBoth(cpu.get(), gpu.get(), 7, 14);
  auto a = cpu->Raycast(kCam, pose, {});
  auto b = gpu->Raycast(kCam, pose, {});
  ASSERT_TRUE(a.ok() && b.ok());
  size_t close = 0;
  for (size_t i = 0; i < a->depth.size(); ++i) close += std::abs(a->depth.data()[i] - b->depth.data()[i]) <= 1e-4f;
  EXPECT_GE(close, a->depth.size() * 99 / 100);
}

// UpdateMesh lists the dirty blocks on the device and reads them back with
// their records once; store entries are cached per slot. Repeated updates
// (some with nothing to do, some after many frames, some after one),
// ray-casts in between, evictions and slots recycled: each returns the
// CPU's count, and every delta and the final mesh match, versions included.
TEST_F(CudaTsdfMapTest, RepeatedIncrementalMeshUpdatesMatchCpu) {
  for (const bool budget : {false, true}) {
    TsdfOptions o;
    if (budget) {
      // Blocks are evicted (host-side dirty flags, removed meshes) and their
      // slots reused. Eviction ties may break differently on the two maps,
      // so this half checks the GPU map against itself: the mesh of every
      // kept block is the one a full re-mesh gives (through a CPU copy).
      o.max_blocks = 400;
      o.budget_policy = BudgetPolicy::kEvictFarthest;
    }
    auto cpu = MakeCpu(o);
    auto gpu = MakeGpu(o);
    ASSERT_TRUE(gpu);
    const auto views = SphereViews();
    std::vector<uint64_t> generations = {0};
    size_t total_remeshed = 0;
    const size_t steps[] = {3, 1, 1, 4, 1, 2, 2};  // views fused before each UpdateMesh
    size_t next = 0;
    for (size_t round = 0; round < 2; ++round) {
      for (size_t step : steps) {
        for (size_t k = 0; k < step; ++k, ++next) {
          const size_t i = next % views.size();
          const DepthMap d = SphereDepth(kCam, views[i], kCentre, kRadius);
          const ImageRgb c = ViewColour(int(i));
          ASSERT_TRUE(gpu->Integrate(d, &c, kCam, views[i]).ok());
          if (!budget) {
            ASSERT_TRUE(cpu->Integrate(d, &c, kCam, views[i]).ok());
          }
          ASSERT_TRUE(gpu->Raycast(kCam, views[(i + 5) % views.size()]).ok());
        }
        const size_t remeshed = gpu->UpdateMesh();
        ASSERT_TRUE(gpu->last_error().ok()) << gpu->last_error().ToString();
        total_remeshed += remeshed;
        if (!budget) {
          ASSERT_EQ(remeshed, cpu->UpdateMesh()) << "round " << round << " after view " << next;
          ASSERT_EQ(gpu->generation(), cpu->generation());
        }
        EXPECT_EQ(gpu->UpdateMesh(), 0u);  // nothing changed since
        generations.push_back(gpu->generation());
      }
    }
    EXPECT_GT(total_remeshed, 100u);
    if (budget) {
      EXPECT_LE(gpu->num_blocks(), 400u);
      // A CPU copy of the GPU map meshes every block from scratch.
      auto copy = Download(*gpu);
      ASSERT_TRUE(copy);
      copy->UpdateMesh();
      const MeshDelta full = copy->MeshChangesSince(0), ours = gpu->MeshChangesSince(0);
      ASSERT_EQ(full.blocks.size(), ours.blocks.size());
      size_t identical = 0;
      for (size_t k = 0; k < full.blocks.size(); ++k) {
        ASSERT_EQ(full.blocks[k].index, ours.blocks[k].index);
        identical += SameBlockMesh(full.blocks[k].mesh, ours.blocks[k].mesh);
      }
      EXPECT_GE(identical * 1000, full.blocks.size() * 995);
      continue;
    }
    ExpectChangesMatch(*cpu, *gpu, generations);
    const TriangleMesh mc = cpu->ExtractMesh(), mg = gpu->ExtractMesh();
    EXPECT_TRUE(mg.Validate().ok());
    EXPECT_EQ(mc.vertices.size(), mg.vertices.size());
    EXPECT_EQ(mc.triangles.size(), mg.triangles.size());
  }
}

// A map uploaded from the CPU meshes every block at its first UpdateMesh
// (host-side dirty flags, more output than the first guess), as the CPU map
// after Load does.
TEST_F(CudaTsdfMapTest, FirstUpdateMeshAfterFromCpuMatchesCpu) {
  auto cpu = MakeCpu();
  const auto views = SphereViews();
  for (size_t i = 0; i < views.size(); ++i) {
    ASSERT_TRUE(cpu->Integrate(SphereDepth(kCam, views[i], kCentre, kRadius), nullptr, kCam, views[i]).ok());
  }
  auto gpu = CudaTsdfMap::FromCpu(*cpu, CudaTsdfConfig{});
  ASSERT_TRUE(gpu.ok()) << gpu.status().ToString();
  auto copy = Download(**gpu);  // the same voxels, meshed from scratch on the CPU
  ASSERT_TRUE(copy);
  EXPECT_EQ((*gpu)->UpdateMesh(), copy->UpdateMesh());
  ASSERT_TRUE((*gpu)->last_error().ok()) << (*gpu)->last_error().ToString();
  EXPECT_EQ((*gpu)->UpdateMesh(), 0u);
  const TriangleMesh a = copy->ExtractMesh(), b = (*gpu)->ExtractMesh();
  EXPECT_GT(b.triangles.size(), 1000u);
  EXPECT_EQ(a.vertices.size(), b.vertices.size());
  EXPECT_EQ(a.triangles, b.triangles);
}

TEST_F(CudaTsdfMapTest, KernelTimesAreReportedWhenAskedFor) {
  auto gpu = MakeGpu();
  ASSERT_TRUE(gpu);
  auto none = gpu->kernel_times();
  ASSERT_TRUE(none.ok());
  EXPECT_EQ(none->integrate_ms, -1);
  gpu->set_kernel_timing(true);
  const SE3 T = SphereViews()[0];
  ASSERT_TRUE(gpu->Integrate(SphereDepth(kCam, T, kCentre, kRadius), nullptr, kCam, T).ok());
  ASSERT_TRUE(gpu->Raycast(kCam, T).ok());
  EXPECT_GT(gpu->UpdateMesh(), 0u);
  auto t = gpu->kernel_times();
  ASSERT_TRUE(t.ok()) << t.status().ToString();
  EXPECT_GT(t->integrate_ms, 0);
  EXPECT_GT(t->raycast_ms, 0);
  EXPECT_GT(t->mesh_ms, 0);
  EXPECT_LT(t->integrate_ms + t->raycast_ms + t->mesh_ms, 1000.0);
}

TEST_F(CudaTsdfMapTest, SaveLoadRoundTripThroughCpu) {
  auto gpu = MakeGpu();
  ASSERT_TRUE(gpu);
  const auto views = SphereViews();
  for (size_t i = 0; i < views.size(); i += 2) {
    ASSERT_TRUE(gpu->Integrate(SphereDepth(kCam, views[i], kCentre, kRadius), nullptr, kCam, views[i]).ok());
  }
  auto cpu = Download(*gpu);
  ASSERT_TRUE(cpu);
  EXPECT_EQ(cpu->num_blocks(), gpu->num_blocks());
  const std::string dir = testing::MakeTempDir("tsdf_cuda");
  ASSERT_TRUE(cpu->Save(dir + "/m.tsdf").ok());
  auto loaded = TsdfMap::Load(dir + "/m.tsdf");
  ASSERT_TRUE(loaded.ok()) << loaded.status().ToString();
  auto gpu2 = CudaTsdfMap::FromCpu(**loaded, CudaTsdfConfig{});
  ASSERT_TRUE(gpu2.ok()) << gpu2.status().ToString();
  auto again = Download(**gpu2);
  ASSERT_TRUE(again);
  const MapDiff d = Compare(*cpu, *again);
  EXPECT_EQ(d.only_a + d.only_b, 0u);
  EXPECT_EQ(d.bit_equal_blocks, cpu->num_blocks());
  // The uploaded map renders and meshes like the original.
  auto r1 = gpu->Raycast(kCam, views[1]);
  auto r2 = (*gpu2)->Raycast(kCam, views[1]);
  ASSERT_TRUE(r1.ok() && r2.ok());
  EXPECT_EQ(std::memcmp(r1->depth.data(), r2->depth.data(), r1->depth.size() * sizeof(float)), 0);
  gpu->UpdateMesh();
  (*gpu2)->UpdateMesh();
  EXPECT_EQ(gpu->ExtractMesh().triangles.size(), (*gpu2)->ExtractMesh().triangles.size());
}

TEST_F(CudaTsdfMapTest, CrowdedTouchedSetGrowsForTheNextFrame) {
  // ~300 of 512 entries: the frame is fused from the device-made work list
  // as it is, and the set grows before the next frame's collection.
  CudaTsdfConfig c;
  c.touched_capacity = 512;
  auto cpu = MakeCpu();
  auto gpu = MakeGpu({}, c);
  ASSERT_TRUE(gpu);
  FuseBoth(cpu.get(), gpu.get(), 0, 3);
  auto back = Download(*gpu);
  ASSERT_TRUE(back);
  ExpectSameVoxels(*cpu, *back);
}

TEST_F(CudaTsdfMapTest, BudgetRefuseAndEvict) {
  TsdfOptions o;
  o.max_blocks = 150;
  o.budget_policy = BudgetPolicy::kRefuse;
  auto refuse = MakeGpu(o);
  ASSERT_TRUE(refuse);
  auto refuse_cpu = MakeCpu(o);
  size_t refused = 0, refused_cpu = 0;
  const auto views = SphereViews();
  for (const SE3& T : views) {
    const DepthMap d = SphereDepth(kCam, T, kCentre, kRadius);
    auto s = refuse->Integrate(d, nullptr, kCam, T);
    auto c = refuse_cpu->Integrate(d, nullptr, kCam, T);
    ASSERT_TRUE(s.ok() && c.ok());
    refused += s->blocks_refused;
    refused_cpu += c->blocks_refused;
  }
  EXPECT_EQ(refuse->num_blocks(), 150u);
  EXPECT_GT(refused, 0u);
  std::cout << "refused: " << refused << " (cuda), " << refused_cpu << " (cpu)\n";

  o.budget_policy = BudgetPolicy::kEvictFarthest;
  auto map = MakeGpu(o);
  ASSERT_TRUE(map);
  size_t evicted = 0;
  for (const SE3& T : views) {
    auto s = map->Integrate(SphereDepth(kCam, T, kCentre, kRadius), nullptr, kCam, T);
    ASSERT_TRUE(s.ok()) << s.status().ToString();
    evicted += s->blocks_evicted;
    EXPECT_LE(map->num_blocks(), 150u);
    map->UpdateMesh();  // meshes of evicted blocks go through "removed" versions
  }
  EXPECT_GT(evicted, 0u);
  const Vec3f cam = views.back().translation().cast<float>();
  const float bs = o.block_size_m();
  double kept = 0;
  for (const BlockIndex& b : map->BlockIndices()) {
    kept += (Vec3f((b.x + 0.5f) * bs, (b.y + 0.5f) * bs, (b.z + 0.5f) * bs) - cam).norm();
  }
  kept /= map->num_blocks();
  EXPECT_LT(kept, 1.2);
  size_t empty = 0;
  for (const BlockMesh& b : map->MeshChangesSince(0).blocks) empty += b.mesh.empty();
  EXPECT_EQ(empty, 0u);
  // Voxels of the kept blocks are still right after slots were recycled:
  // the ray-cast from the last view sees the sphere.
  auto r = map->Raycast(kCam, views.back());
  ASSERT_TRUE(r.ok());
  EXPECT_GT(CountValid(r->depth), 1000u);
}

TEST_F(CudaTsdfMapTest, TwoMapsOnTwoStreamsMatchSequentialRuns) {
  auto s1 = cuda::Stream::Create();
  auto s2 = cuda::Stream::Create();
  ASSERT_TRUE(s1.ok() && s2.ok());
  CudaTsdfConfig c1, c2;
  c1.stream = s1->get();
  c2.stream = s2->get();
  c1.initial_block_capacity = 64;  // pool growth happens while the other map runs
  auto a = MakeGpu({}, c1);
  auto b = MakeGpu({}, c2);
  ASSERT_TRUE(a && b);
  const auto views = SphereViews();
  std::vector<DepthMap> depth;
  for (const SE3& T : views) depth.push_back(SphereDepth(kCam, T, kCentre, kRadius));
  auto run = [&](CudaTsdfMap* map, size_t first, bool* ok) {
    *ok = true;
    for (size_t k = 0; k < views.size(); ++k) {
      const size_t i = (first + k) % views.size();
      const ImageRgb c = ViewColour(int(i));
      *ok = *ok && map->Integrate(depth[i], &c, kCam, views[i]).ok();
      *ok = *ok && map->Raycast(kCam, views[i]).ok();
    }
  };
  bool ok_a = false, ok_b = false;
  std::thread ta(run, a.get(), 0, &ok_a), tb(run, b.get(), 5, &ok_b);
  ta.join();
  tb.join();
  ASSERT_TRUE(ok_a && ok_b);
  auto seq_a = MakeGpu();
  auto seq_b = MakeGpu();
  ASSERT_TRUE(seq_a && seq_b);
  bool ok = false;
  run(seq_a.get(), 0, &ok);
  ASSERT_TRUE(ok);
  run(seq_b.get(), 5, &ok);
  ASSERT_TRUE(ok);
  for (auto [x, y] : {std::pair{a.get(), seq_a.get()}, std::pair{b.get(), seq_b.get()}}) {
    auto cx = Download(*x);
    auto cy = Download(*y);
    ASSERT_TRUE(cx && cy);
    const MapDiff d = Compare(*cx, *cy);
    EXPECT_EQ(d.only_a + d.only_b, 0u);
    EXPECT_EQ(d.bit_equal_blocks, d.common);
  }
}

TEST_F(CudaTsdfMapTest, FullTablesAreAStatusNotACrash) {
  CudaTsdfConfig c;
  c.hash_capacity = 64;
  c.max_hash_capacity = 64;
  auto map = MakeGpu({}, c);
  ASSERT_TRUE(map);
  const SE3 T = SphereViews()[0];
  const DepthMap d = SphereDepth(kCam, T, kCentre, kRadius);
  auto s = map->Integrate(d, nullptr, kCam, T);
  ASSERT_FALSE(s.ok());
  EXPECT_EQ(s.status().code(), StatusCode::kResourceExhausted);
  EXPECT_NE(s.status().message().find("max_hash_capacity"), std::string::npos) << s.status().ToString();
  EXPECT_EQ(map->num_blocks(), 0u);  // unchanged
  EXPECT_TRUE(map->Raycast(kCam, T).ok());

  CudaTsdfConfig p;
  p.initial_block_capacity = 16;
  p.max_block_capacity = 32;
  auto small = MakeGpu({}, p);
  ASSERT_TRUE(small);
  auto t = small->Integrate(d, nullptr, kCam, T);
  ASSERT_FALSE(t.ok());
  EXPECT_EQ(t.status().code(), StatusCode::kResourceExhausted);
  EXPECT_NE(t.status().message().find("max_block_capacity"), std::string::npos) << t.status().ToString();
  EXPECT_EQ(small->num_blocks(), 0u);
  // The budget keeps such a map within its pool.
  TsdfOptions o;
  o.max_blocks = 32;
  auto budgeted = MakeGpu(o, p);
  ASSERT_TRUE(budgeted);
  auto u = budgeted->Integrate(d, nullptr, kCam, T);
  ASSERT_TRUE(u.ok()) << u.status().ToString();
  EXPECT_EQ(budgeted->num_blocks(), 32u);

  // A table that has to grow does so, up to its limit.
  CudaTsdfConfig g;
  g.hash_capacity = 16;
  auto growing = MakeGpu({}, g);
  ASSERT_TRUE(growing);
  auto w = growing->Integrate(d, nullptr, kCam, T);
  ASSERT_TRUE(w.ok()) << w.status().ToString();
  EXPECT_GT(growing->num_blocks(), 16u);
}

TEST_F(CudaTsdfMapTest, BadInputsAreRejected) {
  auto map = MakeGpu();
  ASSERT_TRUE(map);
  const SE3 T = LookAt(Vec3(1, 0, 0), Vec3::Zero());
  EXPECT_EQ(map->Integrate(DepthMap(10, 10, 1.0f), nullptr, kCam, T).status().code(), StatusCode::kInvalidArgument);
  SE3 bad = T;
  bad.translation().x() = std::nan("");
  EXPECT_FALSE(map->Integrate(DepthMap(160, 120, 1.0f), nullptr, kCam, bad).ok());
  EXPECT_FALSE(map->Raycast(kCam, bad).ok());
  ImageRgb small(3, 3);
  EXPECT_FALSE(map->Integrate(DepthMap(160, 120, 1.0f), &small, kCam, T).ok());
  // Host memory where device memory is expected.
  const DepthMap host(160, 120, 1.0f);
  auto h = map->Integrate(host.data(), nullptr, kCam, T);
  ASSERT_FALSE(h.ok());
  EXPECT_NE(h.status().message().find("depth_device"), std::string::npos) << h.status().ToString();
  EXPECT_EQ(map->num_blocks(), 0u);

  CudaTsdfConfig c;
  c.hash_capacity = 1000;
  EXPECT_NE(CudaTsdfMap::Create({}, c).status().message().find("hash_capacity"), std::string::npos);
  c = {};
  c.device = 999;
  EXPECT_NE(CudaTsdfMap::Create({}, c).status().message().find("device"), std::string::npos);
  c = {};
  c.max_block_capacity = 10;
  c.initial_block_capacity = 10;
  TsdfOptions o;
  o.max_blocks = 20;
  EXPECT_NE(CudaTsdfMap::Create(o, c).status().message().find("max_blocks"), std::string::npos);
  o = {};
  o.truncation_m = 0.001f;
  EXPECT_NE(CudaTsdfMap::Create(o, {}).status().message().find("truncation_m"), std::string::npos);
}

TEST_F(CudaTsdfMapTest, DeviceInputsAndOutputsMatchHostOnes) {
  auto host_map = MakeGpu();
  auto dev_map = MakeGpu();
  ASSERT_TRUE(host_map && dev_map);
  auto stream = cuda::Stream::Create();
  ASSERT_TRUE(stream.ok());
  const size_t n = size_t(kCam.width) * kCam.height;
  auto depth_dev = cuda::DeviceBuffer<float>::Allocate(n);
  auto colour_dev = cuda::DeviceBuffer<Rgb8>::Allocate(n);
  ASSERT_TRUE(depth_dev.ok() && colour_dev.ok());
  const auto views = SphereViews();
  for (size_t i = 0; i < views.size(); i += 3) {
    const DepthMap d = SphereDepth(kCam, views[i], kCentre, kRadius);
    const ImageRgb c = ViewColour(int(i));
    ASSERT_TRUE(host_map->Integrate(d, &c, kCam, views[i]).ok());
    // Produced on another stream, then synchronised: valid before the map's stream reads it.
    ASSERT_TRUE(depth_dev->CopyFromHost(d.data(), n, stream->get()).ok());
    ASSERT_TRUE(colour_dev->CopyFromHost(c.data(), n, stream->get()).ok());
    ASSERT_TRUE(stream->Synchronize().ok());
    auto s = dev_map->Integrate(depth_dev->get(), colour_dev->get(), kCam, views[i]);
    ASSERT_TRUE(s.ok()) << s.status().ToString();
  }
  auto a = Download(*host_map);
  auto b = Download(*dev_map);
  ASSERT_TRUE(a && b);
  const MapDiff d = Compare(*a, *b);
  EXPECT_EQ(d.only_a + d.only_b, 0u);
  EXPECT_EQ(d.bit_equal_blocks, d.common);

  RaycastOptions ro;
  ro.compute_normals = true;
  auto host_view = dev_map->Raycast(kCam, views[2], ro);
  ASSERT_TRUE(host_view.ok());
  auto out_depth = cuda::DeviceBuffer<float>::Allocate(n);
  auto out_colour = cuda::DeviceBuffer<Rgb8>::Allocate(n);
  auto out_normals = cuda::DeviceBuffer<float>::Allocate(3 * n);
  ASSERT_TRUE(out_depth.ok() && out_colour.ok() && out_normals.ok());
  RaycastDeviceOutput out{out_depth->get(), out_colour->get(), out_normals->get()};
  ASSERT_TRUE(dev_map->Raycast(kCam, views[2], ro, out).ok());
  DepthMap depth(kCam.width, kCam.height);
  std::vector<float> normals(3 * n);
  ASSERT_TRUE(out_depth->CopyToHost(depth.data(), n, dev_map->stream()).ok());
  ASSERT_TRUE(out_normals->CopyToHost(normals.data(), 3 * n, dev_map->stream()).ok());
  ASSERT_TRUE(cuda::CheckCuda(cudaStreamSynchronize(dev_map->stream()), "sync").ok());
  EXPECT_EQ(std::memcmp(depth.data(), host_view->depth.data(), n * sizeof(float)), 0);
  EXPECT_EQ(std::memcmp(normals.data(), host_view->normals_world.data()->data(), 3 * n * sizeof(float)), 0);
}

}  // namespace
}  // namespace tandem::tsdf
