// tandem_bench_mesh_codec: what coding the service's block meshes with Draco
// costs at each speed setting. Renders a synthetic room, fuses keyframes into
// the CPU TSDF at ground-truth poses, and codes each keyframe's changed
// blocks one by one (as the service does) at every setting in the same run:
// encode and decode time per block and per keyframe, on one thread, and
// bytes per triangle. Also codes the same keyframes' blocks as one mesh per
// keyframe (what batching would save), and counts the blocks the service's
// BlockSendFilter sends per keyframe at several tolerances.
//
//   tandem_bench_mesh_codec [--seed S] [--keyframes N] [--every K] [--voxel M]
#include <algorithm>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <string>
#include <vector>

#include "tandem/common/mesh.h"
#include "tandem/mesh/mesh_codec.h"
#include "tandem/render/renderer.h"
#include "tandem/render/scene.h"
#include "tandem/render/trajectory.h"
#include "tandem/service/block_send_filter.h"
#include "tandem/tsdf/tsdf_map.h"

namespace {

using namespace tandem;
using Clock = std::chrono::steady_clock;

double MsSince(Clock::time_point t) { return std::chrono::duration<double, std::milli>(Clock::now() - t).count(); }

int Fail(const std::string& what) {
  std::fprintf(stderr, "tandem_bench_mesh_codec: %s\n", what.c_str());
  return 1;
}

struct Setting {
  int encode, decode;
};

struct Tally {
  double encode_ms = 0, decode_ms = 0;
  size_t bytes = 0, triangles = 0, blocks = 0;
};

// Codes `mesh` and decodes it back, adding the times and sizes to `t`.
Status CodeOnce(const TriangleMesh& mesh, const mesh::MeshCodecOptions& o, Tally* t) {
  auto t0 = Clock::now();
  auto bytes = mesh::EncodeMesh(mesh, o);
  t->encode_ms += MsSince(t0);
  if (!bytes.ok()) return bytes.status();
  t0 = Clock::now();
  auto back = mesh::DecodeMesh(*bytes, o);
  t->decode_ms += MsSince(t0);
  if (!back.ok()) return back.status();
  t->bytes += bytes->size();
  if (!bytes->empty()) t->triangles += mesh.triangles.size();
  ++t->blocks;
  return Status::Ok();
}

}  // namespace

int main(int argc, char** argv) {
  uint64_t seed = 1;
  int keyframes = 12, every = 10;
  double voxel = 0.01;
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    auto next = [&]() -> const char* {
      if (i + 1 >= argc) {
        std::fprintf(stderr, "tandem_bench_mesh_codec: %s needs a value\n", a.c_str());
        std::exit(2);
      }
      return argv[++i];
    };
    if (a == "--seed") seed = std::strtoull(next(), nullptr, 10);
    else if (a == "--keyframes") keyframes = std::atoi(next());
    else if (a == "--every") every = std::atoi(next());
    else if (a == "--voxel") voxel = std::atof(next());
    else if (a == "-h" || a == "--help") {
      std::printf("usage: tandem_bench_mesh_codec [--seed S] [--keyframes N] [--every K] [--voxel M]\n");
      return 0;
    } else {
      std::fprintf(stderr, "tandem_bench_mesh_codec: unknown argument %s (try --help)\n", a.c_str());
      return 2;
    }
  }
  if (keyframes < 1 || every < 1 || !(voxel > 0)) return Fail("--keyframes, --every and --voxel must be positive");

  auto scene = render::GenerateScene({}, seed);
  if (!scene.ok()) return Fail(scene.status().ToString());
  render::TrajectoryOptions topt;
  topt.num_frames = keyframes * every;
  auto poses = render::GenerateTrajectory(*scene, topt, seed);
  if (!poses.ok()) return Fail(poses.status().ToString());
  const PinholeCamera camera = render::DefaultCamera();
  render::Renderer renderer(*scene, camera);
  tsdf::TsdfOptions to;
  to.voxel_size_m = voxel;
  to.truncation_m = 4 * voxel;
  auto map = tsdf::TsdfMap::Create(to);
  if (!map.ok()) return Fail(map.status().ToString());

  // Each keyframe's changed blocks, as the service publishes them.
  std::vector<std::vector<tsdf::BlockMesh>> changed;
  uint64_t generation = 0;
  for (int k = 0; k < keyframes; ++k) {
    const SE3& T = (*poses)[size_t(k * every)];
    const render::RenderedFrame f = renderer.Render(T);
    auto fused = (*map)->Integrate(f.depth, &f.rgb, camera, T);
    if (!fused.ok()) return Fail(fused.status().ToString());
    (*map)->UpdateMesh();
    tsdf::MeshDelta delta = (*map)->MeshChangesSince(generation);
    generation = delta.generation;
    changed.push_back(std::move(delta.blocks));
  }
  size_t blocks = 0, triangles = 0;
  for (const auto& c : changed) {
    blocks += c.size();
    for (const auto& b : c) triangles += b.mesh.triangles.size();
  }
  std::printf("tandem_bench_mesh_codec: seed %llu, %d keyframes %dx%d (every %d frames), voxel %.3f m: %zu changed "
              "blocks, %zu triangles in all (%.0f blocks, %.0f triangles per keyframe)\n",
              (unsigned long long)seed, keyframes, camera.width, camera.height, every, voxel, blocks, triangles,
              double(blocks) / keyframes, double(triangles) / keyframes);

  // How many of each keyframe's changed blocks the service's BlockSendFilter
  // sends, at several vertex tolerances (its colour and topology rules as
  // they are).
  {
    const std::vector<double> tolerances = {0.0, 0.05 * voxel, 0.1 * voxel, 0.2 * voxel};
    std::printf("\n%-28s", "blocks sent per keyframe at");
    for (double tol : tolerances) std::printf(" %10.1f mm", 1000 * tol);
    std::printf("\n");
    std::vector<std::vector<size_t>> sent(changed.size(), std::vector<size_t>(tolerances.size(), 0));
    for (size_t ti = 0; ti < tolerances.size(); ++ti) {
      service::BlockSendFilter filter(tolerances[ti]);
      for (size_t k = 0; k < changed.size(); ++k) {
        for (const auto& b : changed[k]) {
          if (!filter.ShouldSend(b, /*exact=*/false)) continue;
          filter.Sent(b);
          ++sent[k][ti];
        }
      }
    }
    for (size_t k = 0; k < changed.size(); ++k) {
      std::printf("  keyframe %2zu (%5zu changed)     ", k + 1, changed[k].size());
      for (size_t ti = 0; ti < tolerances.size(); ++ti) std::printf(" %13zu", sent[k][ti]);
      std::printf("\n");
    }
  }

  const mesh::MeshCodecOptions base = mesh::CodecOptionsForVoxel(voxel);
  const std::vector<Setting> settings = {{0, 0}, {5, 5}, {7, 7}, {9, 9}, {10, 10}};
  std::printf("\n%-22s %14s %14s %14s %12s %10s\n", "Draco speed (enc/dec)", "encode us/blk", "encode ms/kf",
              "decode ms/kf", "bytes/tri", "vs 5/5");
  double base_encode = 0;
  for (const Setting& s : settings) {
    mesh::MeshCodecOptions o = base;
    o.encoding_speed = s.encode;
    o.decoding_speed = s.decode;
    Tally t;
    for (const auto& c : changed) {
      for (const auto& b : c) {
        if (Status st = CodeOnce(b.mesh, o, &t); !st.ok()) return Fail(st.ToString());
      }
    }
    if (s.encode == 5 && s.decode == 5) base_encode = t.encode_ms;
    char label[32];
    std::snprintf(label, sizeof(label), "%d/%d per block", s.encode, s.decode);
    std::printf("%-22s %14.1f %14.2f %14.2f %12.2f %9.2fx\n", label, 1000 * t.encode_ms / double(t.blocks),
                t.encode_ms / keyframes, t.decode_ms / keyframes, double(t.bytes) / double(std::max<size_t>(1, t.triangles)),
                base_encode > 0 ? t.encode_ms / base_encode : 1.0);
  }
  // The same triangles as one mesh per keyframe (blocks joined): what the
  // per-block overhead costs.
  for (const Setting& s : {Setting{5, 5}, Setting{10, 10}}) {
    mesh::MeshCodecOptions o = base;
    o.encoding_speed = s.encode;
    o.decoding_speed = s.decode;
    Tally t;
    for (const auto& c : changed) {
      TriangleMesh joined;
      for (const auto& b : c) joined.Append(b.mesh);
      if (Status st = CodeOnce(joined, o, &t); !st.ok()) return Fail(st.ToString());
    }
    char label[32];
    std::snprintf(label, sizeof(label), "%d/%d one mesh per kf", s.encode, s.decode);
    std::printf("%-22s %14s %14.2f %14.2f %12.2f %9.2fx\n", label, "-", t.encode_ms / keyframes,
                t.decode_ms / keyframes, double(t.bytes) / double(std::max<size_t>(1, t.triangles)),
                base_encode > 0 ? t.encode_ms / base_encode : 1.0);
  }
  std::printf("(one thread; per block: each changed block coded alone, as the service sends them)\n");
  return 0;
}
