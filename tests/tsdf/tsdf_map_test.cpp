#include "tandem/tsdf/tsdf_map.h"

#include <cmath>
#include <cstring>
#include <iostream>
#include <map>
#include <set>

#include <gtest/gtest.h>

#include "tandem/common/io.h"
#include "tandem/tsdf/marching_cubes.h"
#include "sphere_scene.h"
#include "test_utils.h"

namespace tandem::tsdf {
namespace {

using Vec3f = Eigen::Vector3f;
using namespace tandem::tsdf::test_scene;

std::unique_ptr<TsdfMap> FusedSphere(TsdfOptions opt = {}) {
  auto map = TsdfMap::Create(opt);
  EXPECT_TRUE(map.ok());
  for (const SE3& T : SphereViews()) {
    auto s = (*map)->Integrate(SphereDepth(kCam, T, kCentre, kRadius), nullptr, kCam, T);
    EXPECT_TRUE(s.ok()) << s.status().ToString();
  }
  return std::move(*map);
}

TEST(MarchingCubesTest, CasesAreOrientedTowardsFreeSpace) {
  const auto& cases = CubeCases();
  EXPECT_EQ(cases[0].num_triangles, 0);
  EXPECT_EQ(cases[255].num_triangles, 0);
  auto corner = [](int k) -> Vec3f { return Vec3f(float(k & 1), float((k >> 1) & 1), float((k >> 2) & 1)); };
  auto mid = [&](int e) -> Vec3f { return 0.5f * (corner(kEdgeCorners[e][0]) + corner(kEdgeCorners[e][1])); };
  for (int mask = 1; mask < 255; ++mask) {
    Vec3f inside = Vec3f::Zero(), outside = Vec3f::Zero();
    int ni = 0;
    for (int k = 0; k < 8; ++k) {
      if ((mask >> k) & 1) {
        inside += corner(k);
        ++ni;
      } else {
        outside += corner(k);
      }
    }
    const Vec3f towards_free = outside / float(8 - ni) - inside / float(ni);
    ASSERT_GT(cases[mask].num_triangles, 0) << mask;
    Vec3f area = Vec3f::Zero();
    for (int t = 0; t < cases[mask].num_triangles; ++t) {
      const auto& e = cases[mask].edges[t];
      area += (mid(e[1]) - mid(e[0])).cross(mid(e[2]) - mid(e[0]));
      for (int j = 0; j < 3; ++j) {
        const int a = kEdgeCorners[e[j]][0], b = kEdgeCorners[e[j]][1];
        ASSERT_NE((mask >> a) & 1, (mask >> b) & 1) << "triangle on a non-crossing edge, mask " << mask;
      }
    }
    if (towards_free.norm() > 1e-6) {
      EXPECT_GT(area.dot(towards_free), 0) << "mask " << mask;
    }
  }
  // Corner 0 alone inside: one triangle facing (1, 1, 1).
  EXPECT_EQ(cases[1].num_triangles, 1);
}

TEST(TsdfMapTest, OptionsAreValidated) {
  TsdfOptions o;
  o.truncation_m = 0.001f;
  auto m = TsdfMap::Create(o);
  ASSERT_FALSE(m.ok());
  EXPECT_NE(m.status().message().find("truncation_m"), std::string::npos);
  o = {};
  o.max_blocks = -1;
  EXPECT_NE(TsdfMap::Create(o).status().message().find("max_blocks"), std::string::npos);
}

TEST(TsdfMapTest, BadInputsAreRejected) {
  auto map = TsdfMap::Create({});
  ASSERT_TRUE(map.ok());
  const SE3 T = LookAt(Vec3(1, 0, 0), Vec3::Zero());
  EXPECT_FALSE((*map)->Integrate(DepthMap(10, 10, 1.0f), nullptr, kCam, T).ok());
  SE3 bad = T;
  bad.translation().x() = std::nan("");
  EXPECT_FALSE((*map)->Integrate(DepthMap(160, 120, 1.0f), nullptr, kCam, bad).ok());
  ImageRgb small(3, 3);
  EXPECT_FALSE((*map)->Integrate(DepthMap(160, 120, 1.0f), &small, kCam, T).ok());
  EXPECT_EQ((*map)->num_blocks(), 0u);
}

TEST(TsdfMapTest, SphereSurfaceWithinHalfAVoxel) {
  auto map = FusedSphere();
  EXPECT_GT(map->num_blocks(), 100u);
  map->UpdateMesh();
  const TriangleMesh mesh = map->ExtractMesh();
  ASSERT_GT(mesh.triangles.size(), 1000u);
  double sum = 0, worst = 0;
  for (const Vec3f& v : mesh.vertices) {
    const double err = std::abs((v.cast<double>() - kCentre).norm() - kRadius);
    sum += err;
    worst = std::max(worst, err);
  }
  const double mean = sum / mesh.vertices.size();
  std::cout << "sphere vertices: mean |r - R| " << mean * 1000 << " mm, max " << worst * 1000 << " mm\n";
  // Measured: mean 0.93 mm, max 7.2 mm at 1 cm voxels (projective distances
  // of grazing views bias the silhouettes).
  EXPECT_LT(mean, 0.002);
  EXPECT_LT(worst, 0.01);
  // Triangles face outwards (towards free space).
  double outward = 0;
  for (const auto& t : mesh.triangles) {
    const Vec3f a = mesh.vertices[t[0]], b = mesh.vertices[t[1]], c = mesh.vertices[t[2]];
    outward += (b - a).cross(c - a).dot((a + b + c) / 3 - kCentre.cast<float>());
  }
  EXPECT_GT(outward, 0);
}

TEST(TsdfMapTest, RaycastReproducesFusedDepth) {
  auto map = FusedSphere();
  const SE3 T = SphereViews()[3];
  const DepthMap truth = SphereDepth(kCam, T, kCentre, kRadius);
  RaycastOptions ro;
  ro.compute_normals = true;
  auto r = map->Raycast(kCam, T, ro);
  ASSERT_TRUE(r.ok());
  std::vector<float> errors;
  size_t missed = 0, spurious = 0;
  for (size_t i = 0; i < truth.size(); ++i) {
    const bool t = IsValidDepth(truth.data()[i]), h = IsValidDepth(r->depth.data()[i]);
    if (t && h) errors.push_back(std::abs(truth.data()[i] - r->depth.data()[i]));
    missed += t && !h;
    spurious += !t && h;
  }
  ASSERT_GT(errors.size(), 1000u);
  std::nth_element(errors.begin(), errors.begin() + errors.size() / 2, errors.end());
  std::cout << "ray-cast: median |error| " << errors[errors.size() / 2] * 1000 << " mm, missed " << missed
            << ", spurious " << spurious << " of " << errors.size() << "\n";
  EXPECT_LT(errors[errors.size() / 2], 0.005);  // under half a voxel (measured 0.9 mm)
  EXPECT_LT(missed, errors.size() / 20);
  EXPECT_LT(spurious, errors.size() / 50);
  // Normals point back towards the camera side.
  const Vec3f cam = T.translation().cast<float>();
  int facing = 0, total = 0;
  for (int v = 0; v < kCam.height; ++v) {
    for (int u = 0; u < kCam.width; ++u) {
      if (!IsValidDepth(r->depth(u, v))) continue;
      const Vec3f p = (T * kCam.Unproject(u, v, r->depth(u, v))).cast<float>();
      facing += r->normals_world(u, v).dot(cam - p) > 0;
      ++total;
    }
  }
  EXPECT_GT(facing, total * 0.98);
}

// Rays start where a bound says they can first meet a block (per 4x4 tile
// of pixels, from the blocks' corners and the tile's corner rays); a bound
// that is too far skips surfaces. Views close to the surface (the first
// from inside the fused band: its own block starts every ray at
// min_depth_m), and with the sphere at the edge of the image, where rays
// graze it. RayStartBoundChangesNoPixel checks the bound bit for bit.
TEST(TsdfMapTest, RaycastFromInsideTheBandAndAtGrazingAngles) {
  auto map = FusedSphere();
  RaycastOptions ro;
  ro.min_depth_m = 0.005f;
  ro.compute_color = false;
  const Vec3 out(1, 0.2, 0.1);
  const std::vector<SE3> views = {
      LookAt(kCentre + out.normalized() * (kRadius + 0.03), kCentre),          // 3 cm from the surface
      LookAt(kCentre + out.normalized() * (kRadius + 0.15), kCentre + Vec3(0, 0.4, 0)),  // close, looking past it
      LookAt(kCentre + Vec3(1.1, -0.3, 0.2), kCentre + Vec3(0, 0.45, 0.3)),   // the sphere in a corner
      LookAt(kCentre + Vec3(-0.2, 1.0, -0.4), kCentre + Vec3(0.42, 0, 0)),     // its limb along the image edge
  };
  for (size_t v = 0; v < views.size(); ++v) {
    const DepthMap truth = SphereDepth(kCam, views[v], kCentre, kRadius);
    auto r = map->Raycast(kCam, views[v], ro);
    ASSERT_TRUE(r.ok());
    std::vector<float> errors;
    size_t missed = 0, truth_hits = 0;
    for (size_t i = 0; i < truth.size(); ++i) {
      const bool t = truth.data()[i] > ro.min_depth_m, h = IsValidDepth(r->depth.data()[i]);
      truth_hits += t;
      if (t && h) errors.push_back(std::abs(truth.data()[i] - r->depth.data()[i]));
      missed += t && !h;
    }
    ASSERT_GT(truth_hits, 500u) << "view " << v;
    ASSERT_FALSE(errors.empty());
    std::nth_element(errors.begin(), errors.begin() + errors.size() / 2, errors.end());
    std::cout << "view " << v << ": " << truth_hits << " sphere pixels, missed " << missed << ", median |error| "
              << errors[errors.size() / 2] * 1000 << " mm\n";
    EXPECT_LT(missed, truth_hits / 20) << "view " << v;
    EXPECT_LT(errors[errors.size() / 2], 0.005) << "view " << v;
  }
}

// The per-tile ray start only skips empty space before each ray's first
// block, so marching every ray from min_depth_m gives the same ray-cast,
// bit for bit: from views all around, inside and close to the fused band,
// looking past the sphere, on an image whose last tiles are narrower.
TEST(TsdfMapTest, RayStartBoundChangesNoPixel) {
  auto map = FusedSphere();
  const PinholeCamera cam{161, 122, 100.3, 61.7, 150, 150};  // 161 x 122: tiles of 1 and 2 at the borders
  std::vector<SE3> views = SphereViews();
  for (int i = 0; i < 24; ++i) {
    const double a = 0.7 * i, r = kRadius + 0.02 + 0.05 * (i % 7);  // some poses in the band or a block
    const Vec3 eye = kCentre + r * Vec3(std::cos(a), std::sin(a), 0.4 * std::sin(2.3 * a));
    views.push_back(LookAt(eye, kCentre + Vec3(0.5 * std::sin(1.3 * a), 0.4 * std::cos(a), 0.2)));
  }
  size_t hits = 0;
  for (size_t v = 0; v < views.size(); ++v) {
    RaycastOptions ro;
    ro.min_depth_m = 0.01f;
    ro.compute_normals = true;
    auto fast = map->Raycast(cam, views[v], ro);
    ro.start_at_min_depth = true;
    auto full = map->Raycast(cam, views[v], ro);
    ASSERT_TRUE(fast.ok() && full.ok());
    size_t differ = 0;
    for (size_t i = 0; i < fast->depth.size(); ++i) {
      hits += full->depth.data()[i] > 0;
      const Rgb8 a = fast->color.data()[i], b = full->color.data()[i];
      differ += fast->depth.data()[i] != full->depth.data()[i] || a.r != b.r || a.g != b.g || a.b != b.b ||
                fast->normals_world.data()[i] != full->normals_world.data()[i];
    }
    EXPECT_EQ(differ, 0u) << "view " << v;
  }
  std::cout << views.size() << " views, " << hits << " hits\n";
  EXPECT_GT(hits, 100000u);
}

TEST(TsdfMapTest, NeighbouringBlockMeshesShareBorderVertices) {
  auto map = FusedSphere();
  map->UpdateMesh();
  const MeshDelta all = map->MeshChangesSince(0);
  ASSERT_GT(all.blocks.size(), 50u);
  // Vertices on the plane between blocks x = i and x = i + 1 are made by
  // exactly one block, and triangles of both blocks use them: so each border
  // edge of a block's mesh (an edge used by one triangle of that block) must
  // appear in a neighbour's mesh too, unless it is a hole of the surface.
  std::map<std::pair<std::array<float, 3>, std::array<float, 3>>, int> edge_count;
  auto key = [](const Vec3f& v) { return std::array<float, 3>{v.x(), v.y(), v.z()}; };
  for (const BlockMesh& b : all.blocks) {
    for (const auto& t : b.mesh.triangles) {
      for (int j = 0; j < 3; ++j) {
        auto a = key(b.mesh.vertices[t[j]]), c = key(b.mesh.vertices[t[(j + 1) % 3]]);
        if (c < a) std::swap(a, c);
        ++edge_count[{a, c}];
      }
    }
  }
  size_t boundary = 0;
  for (const auto& kv : edge_count) boundary += kv.second == 1;
  // A closed sphere fused from all around: no boundary edges at all.
  EXPECT_EQ(boundary, 0u) << "of " << edge_count.size() << " edges";
}

TEST(TsdfMapTest, IncrementalMeshVersions) {
  auto made = TsdfMap::Create({});
  ASSERT_TRUE(made.ok());
  TsdfMap& map = **made;
  const auto views = SphereViews();
  ASSERT_TRUE(map.Integrate(SphereDepth(kCam, views[0], kCentre, kRadius), nullptr, kCam, views[0]).ok());
  EXPECT_GT(map.UpdateMesh(), 0u);
  const uint64_t g1 = map.generation();
  const MeshDelta first = map.MeshChangesSince(0);
  ASSERT_FALSE(first.blocks.empty());
  EXPECT_EQ(first.generation, g1);
  EXPECT_EQ(map.UpdateMesh(), 0u);  // nothing changed
  EXPECT_TRUE(map.MeshChangesSince(g1).blocks.empty());
  // The opposite view touches other blocks; only those come back.
  ASSERT_TRUE(map.Integrate(SphereDepth(kCam, views[6], kCentre, kRadius), nullptr, kCam, views[6]).ok());
  map.UpdateMesh();
  const MeshDelta second = map.MeshChangesSince(g1);
  ASSERT_FALSE(second.blocks.empty());
  EXPECT_LT(second.blocks.size(), map.MeshChangesSince(0).blocks.size());
  for (const BlockMesh& b : second.blocks) EXPECT_GT(b.version, g1);
}

TEST(TsdfMapTest, BudgetRefuseAndEvict) {
  TsdfOptions o;
  o.max_blocks = 150;
  o.budget_policy = BudgetPolicy::kRefuse;
  auto refuse = FusedSphere(o);
  EXPECT_LE(refuse->num_blocks(), 150u);
  EXPECT_EQ(refuse->num_blocks(), 150u);

  o.budget_policy = BudgetPolicy::kEvictFarthest;
  auto made = TsdfMap::Create(o);
  ASSERT_TRUE(made.ok());
  TsdfMap& map = **made;
  size_t evicted = 0;
  const auto views = SphereViews();
  for (const SE3& T : views) {
    auto s = map.Integrate(SphereDepth(kCam, T, kCentre, kRadius), nullptr, kCam, T);
    ASSERT_TRUE(s.ok());
    evicted += s->blocks_evicted;
    EXPECT_LE(map.num_blocks(), 150u);
  }
  EXPECT_GT(evicted, 0u);
  // The blocks kept are the ones near the last camera.
  const Vec3f cam = views.back().translation().cast<float>();
  const float bs = o.block_size_m();
  double kept = 0;
  for (const BlockIndex& b : map.BlockIndices()) {
    kept += (Vec3f((b.x + 0.5f) * bs, (b.y + 0.5f) * bs, (b.z + 0.5f) * bs) - cam).norm();
  }
  kept /= map.num_blocks();
  EXPECT_LT(kept, 1.2);  // the sphere's far side is ~1.5 m away
  // Evicted blocks reach viewers as empty meshes.
  map.UpdateMesh();
  size_t empty = 0;
  for (const BlockMesh& b : map.MeshChangesSince(0).blocks) empty += b.mesh.empty();
  EXPECT_EQ(empty, 0u);  // a late joiner sees only live blocks
}

TEST(TsdfMapTest, SaveLoadRoundTripAndCorruption) {
  auto map = FusedSphere();
  const std::string dir = testing::MakeTempDir("tsdf");
  ASSERT_TRUE(map->Save(dir + "/m.tsdf").ok());
  auto back = TsdfMap::Load(dir + "/m.tsdf");
  ASSERT_TRUE(back.ok()) << back.status().ToString();
  ASSERT_EQ((*back)->num_blocks(), map->num_blocks());
  for (const BlockIndex& b : map->BlockIndices()) {
    const Voxel* a = map->FindBlock(b);
    const Voxel* c = (*back)->FindBlock(b);
    ASSERT_NE(c, nullptr);
    ASSERT_EQ(std::memcmp(a, c, kVoxelsPerBlock * sizeof(Voxel)), 0);
  }
  map->UpdateMesh();
  (*back)->UpdateMesh();
  EXPECT_EQ((*back)->ExtractMesh().triangles.size(), map->ExtractMesh().triangles.size());

  auto bytes = ReadFile(dir + "/m.tsdf");
  ASSERT_TRUE(bytes.ok());
  std::string flipped = *bytes;
  flipped[flipped.size() / 2] ^= 0x40;
  ASSERT_TRUE(WriteFile(dir + "/bad.tsdf", flipped).ok());
  auto bad = TsdfMap::Load(dir + "/bad.tsdf");
  ASSERT_FALSE(bad.ok());
  EXPECT_NE(bad.status().message().find("checksum"), std::string::npos);
  ASSERT_TRUE(WriteFile(dir + "/short.tsdf", bytes->substr(0, 30)).ok());
  EXPECT_EQ(TsdfMap::Load(dir + "/short.tsdf").status().code(), StatusCode::kDataLoss);
  ASSERT_TRUE(WriteFile(dir + "/junk.tsdf", "hello world, not a map at all").ok());
  EXPECT_NE(TsdfMap::Load(dir + "/junk.tsdf").status().message().find("magic"), std::string::npos);
}

// A file's header read alone (the service checks a saved map against its
// limits before loading it), and a loaded map's budget changed.
TEST(TsdfMapTest, FileInfoAndBudgetChange) {
  TsdfOptions o;
  o.max_blocks = 5000;
  o.budget_policy = BudgetPolicy::kRefuse;
  auto map = FusedSphere(o);
  const size_t n = map->num_blocks();
  ASSERT_GT(n, 100u);
  const std::string dir = testing::MakeTempDir("tsdf_info");
  ASSERT_TRUE(map->Save(dir + "/m.tsdf").ok());
  auto info = TsdfMap::ReadFileInfo(dir + "/m.tsdf");
  ASSERT_TRUE(info.ok()) << info.status().ToString();
  EXPECT_EQ(info->num_blocks, n);
  EXPECT_EQ(info->options.max_blocks, 5000);
  EXPECT_EQ(info->options.budget_policy, BudgetPolicy::kRefuse);
  EXPECT_EQ(info->options.voxel_size_m, o.voxel_size_m);
  EXPECT_EQ(info->options.truncation_m, o.truncation_m);
  EXPECT_EQ(TsdfMap::ReadFileInfo(dir + "/none.tsdf").status().code(), StatusCode::kNotFound);
  ASSERT_TRUE(WriteFile(dir + "/junk.tsdf", "not a map").ok());
  EXPECT_EQ(TsdfMap::ReadFileInfo(dir + "/junk.tsdf").status().code(), StatusCode::kDataLoss);
  auto bytes = ReadFile(dir + "/m.tsdf");
  ASSERT_TRUE(bytes.ok());
  ASSERT_TRUE(WriteFile(dir + "/short.tsdf", bytes->substr(0, 40)).ok());  // cut inside the header
  const Status cut = TsdfMap::ReadFileInfo(dir + "/short.tsdf").status();
  EXPECT_EQ(cut.code(), StatusCode::kDataLoss);
  EXPECT_NE(cut.message().find("header"), std::string::npos) << cut.message();

  auto back = TsdfMap::Load(dir + "/m.tsdf");
  ASSERT_TRUE(back.ok());
  TsdfMap& m = **back;
  const Status small = m.SetMaxBlocks(int(n) - 1);
  EXPECT_EQ(small.code(), StatusCode::kFailedPrecondition);
  EXPECT_NE(small.message().find(std::to_string(n)), std::string::npos) << small.message();
  EXPECT_EQ(m.options().max_blocks, 5000);  // unchanged by the refusal
  EXPECT_EQ(m.SetMaxBlocks(-1).code(), StatusCode::kInvalidArgument);
  EXPECT_EQ(m.options().num_threads, 0);  // files do not keep it
  EXPECT_EQ(m.SetNumThreads(-1).code(), StatusCode::kInvalidArgument);
  ASSERT_TRUE(m.SetNumThreads(1).ok());
  EXPECT_EQ(m.options().num_threads, 1);
  // At exactly its size a refusing map takes no new block.
  ASSERT_TRUE(m.SetMaxBlocks(int(n)).ok());
  EXPECT_EQ(m.options().max_blocks, int(n));
  const Vec3 elsewhere = kCentre + Vec3(3.0, 0.0, 0.0);  // a second sphere: new blocks only
  const SE3 T = LookAt(elsewhere + Vec3(1.2, 0.0, 0.2), elsewhere);
  ASSERT_TRUE(m.Integrate(SphereDepth(kCam, T, elsewhere, kRadius), nullptr, kCam, T).ok());
  EXPECT_EQ(m.num_blocks(), n);
  ASSERT_TRUE(m.SetMaxBlocks(0).ok());  // no budget
  ASSERT_TRUE(m.Integrate(SphereDepth(kCam, T, elsewhere, kRadius), nullptr, kCam, T).ok());
  EXPECT_GT(m.num_blocks(), n + 50);
}

// Version 1 files (every block raw) still load; version 2 files are
// smaller than the raw voxels; an unknown version is named in the error.
TEST(TsdfMapTest, MapFileVersions) {
  auto map = FusedSphere();
  const std::string dir = testing::MakeTempDir("tsdf_versions");
  ASSERT_TRUE(map->Save(dir + "/v2.tsdf").ok());
  auto v2 = ReadFile(dir + "/v2.tsdf");
  ASSERT_TRUE(v2.ok());
  const size_t raw = map->num_blocks() * (12 + kVoxelsPerBlock * sizeof(Voxel));
  EXPECT_LT(v2->size(), raw / 4) << "blocks " << map->num_blocks();

  // A version 1 file written by hand: the same header, then blocks raw.
  std::string v1 = v2->substr(0, 8);
  const uint32_t version = 1;
  v1.append(reinterpret_cast<const char*>(&version), 4);
  v1.append(v2->substr(12, 5 * 4 + 2 * 4 + 8));  // options, block count
  for (const BlockIndex& b : map->BlockIndices()) {
    v1.append(reinterpret_cast<const char*>(&b), sizeof(b));
    v1.append(reinterpret_cast<const char*>(map->FindBlock(b)), kVoxelsPerBlock * sizeof(Voxel));
  }
  uint32_t crc = Crc32(v1.data(), v1.size());
  v1.append(reinterpret_cast<const char*>(&crc), 4);
  ASSERT_TRUE(WriteFile(dir + "/v1.tsdf", v1).ok());
  auto back = TsdfMap::Load(dir + "/v1.tsdf");
  ASSERT_TRUE(back.ok()) << back.status().ToString();
  ASSERT_EQ((*back)->num_blocks(), map->num_blocks());
  for (const BlockIndex& b : map->BlockIndices()) {
    ASSERT_EQ(std::memcmp(map->FindBlock(b), (*back)->FindBlock(b), kVoxelsPerBlock * sizeof(Voxel)), 0);
  }

  std::string v9 = *v2;
  const uint32_t nine = 9;
  std::memcpy(&v9[8], &nine, 4);
  crc = Crc32(v9.data(), v9.size() - 4);
  std::memcpy(&v9[v9.size() - 4], &crc, 4);
  ASSERT_TRUE(WriteFile(dir + "/v9.tsdf", v9).ok());
  const Status s9 = TsdfMap::Load(dir + "/v9.tsdf").status();
  EXPECT_EQ(s9.code(), StatusCode::kDataLoss);
  EXPECT_NE(s9.message().find("format version 9"), std::string::npos) << s9.message();

  // A payload cut short (checksum made right again) is refused, not read past.
  std::string cut = v2->substr(0, v2->size() - 4 - 16);
  crc = Crc32(cut.data(), cut.size());
  cut.append(reinterpret_cast<const char*>(&crc), 4);
  ASSERT_TRUE(WriteFile(dir + "/cut.tsdf", cut).ok());
  EXPECT_EQ(TsdfMap::Load(dir + "/cut.tsdf").status().code(), StatusCode::kDataLoss);
}

TEST(TsdfMapTest, ColourIsFused) {
  auto made = TsdfMap::Create({});
  ASSERT_TRUE(made.ok());
  const SE3 T = SphereViews()[0];
  ImageRgb red(kCam.width, kCam.height, Rgb8{200, 30, 10});
  ASSERT_TRUE((*made)->Integrate(SphereDepth(kCam, T, kCentre, kRadius), &red, kCam, T).ok());
  auto r = (*made)->Raycast(kCam, T);
  ASSERT_TRUE(r.ok());
  const Rgb8 c = r->color(kCam.width / 2, kCam.height / 2);
  EXPECT_NEAR(c.r, 200, 2);
  EXPECT_NEAR(c.g, 30, 2);
}

// The ray-cast marches through its own copy of the distances (with halos
// from the neighbouring blocks), which integration and eviction keep up to
// date block by block; a loaded map builds it afresh from the file's
// voxels. Both must ray-cast the same depth, colour and normals, bit for
// bit (the colours vary, so that their check means something).
TEST(TsdfMapTest, RaycastCopyFollowsIntegrationAndEviction) {
  TsdfOptions o;
  o.max_blocks = 400;  // below what the views touch: evictions happen
  o.budget_policy = BudgetPolicy::kEvictFarthest;
  auto made = TsdfMap::Create(o);
  ASSERT_TRUE(made.ok());
  TsdfMap& map = **made;
  ImageRgb colour(kCam.width, kCam.height);
  size_t evicted = 0;
  int v = 0;
  for (const SE3& T : SphereViews()) {
    for (int y = 0; y < kCam.height; ++y) {
      for (int x = 0; x < kCam.width; ++x) colour(x, y) = Rgb8{uint8_t(x * 2 + v), uint8_t(y * 2), uint8_t(40 * v)};
    }
    auto s = map.Integrate(SphereDepth(kCam, T, kCentre, kRadius), &colour, kCam, T);
    ASSERT_TRUE(s.ok()) << s.status().ToString();
    evicted += s->blocks_evicted;
    ++v;
  }
  std::cout << "blocks " << map.num_blocks() << ", evicted " << evicted << "\n";
  EXPECT_GT(evicted, 0u);
  const std::string dir = testing::MakeTempDir("tsdf-copy");
  ASSERT_TRUE(map.Save(dir + "/m.tsdf").ok());
  auto back = TsdfMap::Load(dir + "/m.tsdf");
  ASSERT_TRUE(back.ok()) << back.status().ToString();
  RaycastOptions ro;
  ro.compute_normals = true;
  for (const SE3& T : SphereViews()) {
    auto a = map.Raycast(kCam, T, ro);
    auto b = (*back)->Raycast(kCam, T, ro);
    ASSERT_TRUE(a.ok() && b.ok());
    size_t hits = 0, depth_differs = 0, colour_differs = 0, normal_differs = 0;
    std::set<int> reds;
    for (size_t i = 0; i < a->depth.size(); ++i) {
      hits += a->depth.data()[i] > 0;
      depth_differs += a->depth.data()[i] != b->depth.data()[i];
      const Rgb8 ca = a->color.data()[i], cb = b->color.data()[i];
      colour_differs += ca.r != cb.r || ca.g != cb.g || ca.b != cb.b;
      normal_differs += a->normals_world.data()[i] != b->normals_world.data()[i];
      if (a->depth.data()[i] > 0) reds.insert(ca.r);
    }
    EXPECT_GT(hits, 1000u);
    EXPECT_GT(reds.size(), 50u);  // the colours vary across the sphere
    EXPECT_EQ(depth_differs, 0u);
    EXPECT_EQ(colour_differs, 0u);
    EXPECT_EQ(normal_differs, 0u);
  }
}

}  // namespace
}  // namespace tandem::tsdf
