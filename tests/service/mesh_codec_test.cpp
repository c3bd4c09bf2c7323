// Draco block coding: round trip within the lattice step, bit-identical
// shared border vertices between neighbouring blocks, and no crash on
// garbage. Block meshes come from fusing rendered depth into a TsdfMap.
#include <cstring>
#include <iostream>
#include <map>
#include <set>
#include <random>

#include <gtest/gtest.h>

#include "tandem/mesh/mesh_codec.h"
#include "tandem/render/renderer.h"
#include "tandem/render/scene.h"
#include "tandem/render/trajectory.h"
#include "tandem/tsdf/tsdf_map.h"

namespace tandem::mesh {
namespace {

// Block meshes of a small fused sequence (shared by the tests).
const std::vector<tsdf::BlockMesh>& Blocks() {
  static const std::vector<tsdf::BlockMesh> blocks = [] {
    auto scene = render::GenerateScene({}, 7);
    EXPECT_TRUE(scene.ok());
    render::TrajectoryOptions topt;
    topt.num_frames = 20;
    auto poses = render::GenerateTrajectory(*scene, topt, 7);
    EXPECT_TRUE(poses.ok());
    const PinholeCamera K = render::DefaultCamera().Resized(320, 240);
    render::Renderer renderer(*scene, K);
    auto map = tsdf::TsdfMap::Create({});
    EXPECT_TRUE(map.ok());
    for (const SE3& T : *poses) {
      render::RenderedFrame f = renderer.Render(T);
      EXPECT_TRUE((*map)->Integrate(f.depth, &f.rgb, K, T).ok());
    }
    (*map)->UpdateMesh();
    std::vector<tsdf::BlockMesh> out;
    for (auto& b : (*map)->MeshChangesSince(0).blocks) {
      if (!b.mesh.empty()) out.push_back(std::move(b));
    }
    return out;
  }();
  return blocks;
}

using Key = std::array<uint32_t, 3>;
Key Bits(const Eigen::Vector3f& v) {
  Key k;
  std::memcpy(k.data(), v.data(), 12);
  return k;
}

TEST(MeshCodecTest, RoundTripStaysWithinTheLatticeStep) {
  const MeshCodecOptions opt = CodecOptionsForVoxel(0.01);
  size_t bytes = 0, triangles = 0, decoded_triangles = 0;
  ASSERT_GT(Blocks().size(), 100u);
  for (const tsdf::BlockMesh& b : Blocks()) {
    auto enc = EncodeMesh(b.mesh, opt);
    ASSERT_TRUE(enc.ok()) << enc.status().ToString();
    auto dec = DecodeMesh(*enc, opt);
    ASSERT_TRUE(dec.ok()) << dec.status().ToString();
    if (enc->empty()) {  // all its triangles are degenerate on the lattice
      EXPECT_LT(b.mesh.SurfaceArea(), 1e-6);
      continue;
    }
    bytes += enc->size();
    triangles += b.mesh.triangles.size();
    decoded_triangles += dec->triangles.size();
    ASSERT_EQ(dec->colors.size(), dec->vertices.size());
    EXPECT_LE(dec->triangles.size(), b.mesh.triangles.size());
    // Every decoded vertex is the lattice point of an original vertex, with
    // that vertex's colour.
    std::map<Key, Rgb8> snapped;
    for (size_t i = 0; i < b.mesh.vertices.size(); ++i) {
      Eigen::Vector3f s;
      for (int a = 0; a < 3; ++a) s[a] = SnapToLattice(b.mesh.vertices[i][a], opt.step);
      EXPECT_LE((s - b.mesh.vertices[i]).cwiseAbs().maxCoeff(), opt.step * 0.5 + 1e-7);
      snapped[Bits(s)] = b.mesh.colors[i];
    }
    for (size_t i = 0; i < dec->vertices.size(); ++i) {
      auto it = snapped.find(Bits(dec->vertices[i]));
      if (it == snapped.end()) {
        double best = 1e9;
        for (const auto& v : b.mesh.vertices) best = std::min(best, double((v - dec->vertices[i]).norm()));
        FAIL() << "decoded vertex " << dec->vertices[i].transpose() << " is not a snapped input vertex; nearest input at "
               << best / opt.step << " steps; block has " << b.mesh.vertices.size() << " vertices, " << enc->size()
               << " bytes";
      }
      EXPECT_EQ(it->second.r, dec->colors[i].r);
      EXPECT_EQ(it->second.g, dec->colors[i].g);
      EXPECT_EQ(it->second.b, dec->colors[i].b);
    }
    // Surface is kept: Draco may only drop triangles degenerate on the lattice.
    // Each vertex moves at most step * sqrt(3) / 2, so a triangle's area
    // changes by less than its perimeter times the step.
    double bound = 0;
    for (const auto& t : b.mesh.triangles) {
      const auto &p0 = b.mesh.vertices[t[0]], &p1 = b.mesh.vertices[t[1]], &p2 = b.mesh.vertices[t[2]];
      bound += ((p1 - p0).norm() + (p2 - p1).norm() + (p0 - p2).norm()) * opt.step;
    }
    EXPECT_NEAR(dec->SurfaceArea(), b.mesh.SurfaceArea(), bound);
  }
  EXPECT_GE(decoded_triangles, triangles * 99 / 100);
  std::cout << Blocks().size() << " blocks, " << triangles << " triangles, " << bytes << " bytes: "
            << double(bytes) / triangles << " bytes/triangle (step = voxel/256)\n";
  EXPECT_LT(double(bytes) / triangles, 12.0);
}

TEST(MeshCodecTest, NeighbouringBlocksDecodeSharedVerticesIdentically) {
  const MeshCodecOptions opt = CodecOptionsForVoxel(0.01);
  // Which blocks hold each original vertex (the TSDF shares border vertices exactly).
  std::map<Key, std::vector<size_t>> owners;
  std::vector<TriangleMesh> decoded;
  for (size_t bi = 0; bi < Blocks().size(); ++bi) {
    const TriangleMesh& m = Blocks()[bi].mesh;
    for (const auto& v : m.vertices) {
      auto& o = owners[Bits(v)];
      if (o.empty() || o.back() != bi) o.push_back(bi);
    }
    auto enc = EncodeMesh(m, opt);
    ASSERT_TRUE(enc.ok()) << enc.status().ToString();
    auto dec = DecodeMesh(*enc, opt);
    ASSERT_TRUE(dec.ok());
    decoded.push_back(std::move(*dec));
  }
  // A shared vertex must decode to the same bits in every block that has it:
  // its lattice point. (It may be missing from a block where all its
  // triangles were degenerate on the lattice; that must stay rare.)
  std::vector<std::set<Key>> decoded_sets;
  for (const TriangleMesh& m : decoded) {
    decoded_sets.emplace_back();
    for (const auto& v : m.vertices) decoded_sets.back().insert(Bits(v));
  }
  size_t shared = 0, dropped = 0;
  for (const auto& [key, blocks] : owners) {
    if (blocks.size() < 2) continue;
    Eigen::Vector3f v, s;
    std::memcpy(v.data(), key.data(), 12);
    for (int a = 0; a < 3; ++a) s[a] = SnapToLattice(v[a], opt.step);
    ASSERT_LE((s - v).cwiseAbs().maxCoeff(), opt.step * 0.5 + 1e-7);
    for (size_t b : blocks) {
      if (!decoded_sets[b].count(Bits(s))) ++dropped;
    }
    ++shared;
  }
  EXPECT_LT(dropped, shared / 100);
  std::cout << shared << " border vertices shared between blocks\n";
  EXPECT_GT(shared, 1000u);
}

TEST(MeshCodecTest, GarbageGivesAnErrorNotACrash) {
  const MeshCodecOptions opt;
  std::mt19937 rng(5);
  for (int i = 0; i < 200; ++i) {
    std::string junk(1 + rng() % 300, '\0');
    for (char& c : junk) c = char(rng());
    EXPECT_FALSE(DecodeMesh(junk, opt).ok());
  }
  EXPECT_FALSE(DecodeMesh("DRACO", opt).ok());
  auto enc = EncodeMesh(Blocks().front().mesh, opt);
  ASSERT_TRUE(enc.ok());
  for (size_t n = 1; n + 1 < enc->size(); n += 3) EXPECT_FALSE(DecodeMesh(enc->substr(0, n), opt).ok()) << n;
  // Flipped bytes may decode to some other mesh, but must not crash.
  for (int i = 0; i < 300; ++i) {
    std::string bad = *enc;
    bad[rng() % bad.size()] ^= char(1 + rng() % 255);
    auto r = DecodeMesh(bad, opt);
    if (r.ok()) {
      EXPECT_TRUE(r->Validate().ok());
    }
  }
  EXPECT_TRUE(DecodeMesh("", opt).ok());
}

TEST(MeshCodecTest, RejectsBadInput) {
  MeshCodecOptions opt;
  TriangleMesh m;
  m.vertices = {{0, 0, 0}, {1, 0, 0}, {0, 1, 0}};
  m.triangles = {{0, 1, 5}};
  EXPECT_FALSE(EncodeMesh(m, opt).ok());
  m.triangles = {{0, 1, 2}};
  m.vertices[1].x() = std::nanf("");
  EXPECT_FALSE(EncodeMesh(m, opt).ok());
  opt.step = 0;
  EXPECT_FALSE(EncodeMesh(m, opt).ok());
  auto empty = EncodeMesh(TriangleMesh{}, MeshCodecOptions{});
  ASSERT_TRUE(empty.ok());
  EXPECT_TRUE(empty->empty());
}

}  // namespace
}  // namespace tandem::mesh
