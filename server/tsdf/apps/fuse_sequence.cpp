// tandem_fuse: fuses the depth maps of a recorded sequence into a TSDF at the
// sequence's ground-truth poses, then writes the mesh, the map and ray-cast
// depth maps (for evaluation against the sequence's depth).
//
//   tandem_fuse --sequence DIR --out DIR [--config configs/server/tsdf.yaml]
//               [--stride N] [--raycast-every N] [--max-frames N]
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <string>
#include <vector>

#include "tandem/common/config.h"
#include "tandem/common/io.h"
#include "tandem/common/mesh.h"
#include "tandem/common/parallel.h"
#include "tandem/dataset/dataset.h"
#include "tandem/tsdf/tsdf_map.h"

namespace {

using namespace tandem;
using Clock = std::chrono::steady_clock;

void Usage() {
  std::cerr << "usage: tandem_fuse --sequence DIR --out DIR [--config FILE] [--stride N] [--raycast-every N]\n"
               "                   [--max-frames N]\n"
               "Fuses the sequence's depth at its ground-truth poses into a TSDF; writes mesh.ply,\n"
               "map.tsdf, fusion.json and raycast/ (depth rendered from the map, with depth.txt).\n";
}

Status LoadTsdfConfig(const std::string& path, tsdf::TsdfOptions* o) {
  TANDEM_ASSIGN_OR_RETURN(ConfigReader cfg, ConfigReader::FromFile(path));
  TANDEM_RETURN_IF_ERROR(cfg.Get("voxel_size_m", &o->voxel_size_m, 1e-4, 1.0));
  TANDEM_RETURN_IF_ERROR(cfg.Get("truncation_m", &o->truncation_m, 1e-4, 10.0));
  TANDEM_RETURN_IF_ERROR(cfg.Get("max_weight", &o->max_weight, 1.0, 1e6));
  TANDEM_RETURN_IF_ERROR(cfg.Get("min_depth_m", &o->min_depth_m, 0.0, 100.0));
  TANDEM_RETURN_IF_ERROR(cfg.Get("max_depth_m", &o->max_depth_m, 0.01, 1000.0));
  TANDEM_RETURN_IF_ERROR(cfg.Get("max_blocks", &o->max_blocks, 0, 1 << 30));
  std::string policy = tsdf::BudgetPolicyName(o->budget_policy);
  TANDEM_RETURN_IF_ERROR(cfg.GetChoice("budget_policy", &policy, {"refuse", "evict_farthest"}));
  o->budget_policy = policy == "refuse" ? tsdf::BudgetPolicy::kRefuse : tsdf::BudgetPolicy::kEvictFarthest;
  TANDEM_RETURN_IF_ERROR(cfg.Get("num_threads", &o->num_threads, 0, 1024));
  TANDEM_RETURN_IF_ERROR(cfg.Finish());
  Status v = o->Validate();
  if (!v.ok()) return InvalidArgument(path + ": " + v.message());
  return Status::Ok();
}

double Ms(Clock::time_point a, Clock::time_point b) { return std::chrono::duration<double, std::milli>(b - a).count(); }

double Median(std::vector<double> v) {
  if (v.empty()) return 0;
  std::nth_element(v.begin(), v.begin() + v.size() / 2, v.end());
  return v[v.size() / 2];
}

int Run(int argc, char** argv) {
  std::string sequence, out, config;
  int stride = 1, raycast_every = 10, max_frames = 0;
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    auto value = [&]() -> std::string {
      if (i + 1 >= argc) {
        std::cerr << "tandem_fuse: " << a << " needs a value\n";
        std::exit(2);
      }
      return argv[++i];
    };
    auto integer = [&](int min) {
      const std::string v = value();
      char* end = nullptr;
      const long n = std::strtol(v.c_str(), &end, 10);
      if (v.empty() || *end || n < min) {
        std::cerr << "tandem_fuse: " << a << " needs an integer >= " << min << ", got '" << v << "'\n";
        std::exit(2);
      }
      return int(n);
    };
    if (a == "--sequence") sequence = value();
    else if (a == "--out") out = value();
    else if (a == "--config") config = value();
    else if (a == "--stride") stride = integer(1);
    else if (a == "--raycast-every") raycast_every = integer(0);
    else if (a == "--max-frames") max_frames = integer(0);
    else if (a == "-h" || a == "--help") {
      Usage();
      return 0;
    } else {
      std::cerr << "tandem_fuse: unknown option '" << a << "'\n";
      Usage();
      return 2;
    }
  }
  if (sequence.empty() || out.empty()) {
    Usage();
    return 2;
  }
  tsdf::TsdfOptions options;
  if (!config.empty()) {
    Status s = LoadTsdfConfig(config, &options);
    if (!s.ok()) {
      std::cerr << "tandem_fuse: " << s.message() << "\n";
      return 2;
    }
  }
  auto ds = OpenDataset(sequence);
  if (!ds.ok()) {
    std::cerr << "tandem_fuse: " << ds.status().message() << "\n";
    return 2;
  }
  std::error_code ec;
  std::filesystem::create_directories(out + "/raycast", ec);
  if (ec) {
    std::cerr << "tandem_fuse: cannot create '" << out << "/raycast': " << ec.message() << "\n";
    return 2;
  }
  auto made = tsdf::TsdfMap::Create(options);
  if (!made.ok()) {
    std::cerr << "tandem_fuse: " << made.status().message() << "\n";
    return 2;
  }
  tsdf::TsdfMap& map = **made;
  const Dataset& data = **ds;
  const PinholeCamera& K = data.camera();
  size_t n = data.size();
  if (max_frames > 0) n = std::min(n, size_t(max_frames) * stride);
  std::vector<double> t_integrate, t_raycast, t_mesh;
  std::ofstream depth_list(out + "/raycast/depth.txt");
  depth_list << "# timestamp file (z-depth ray-cast from the fused map, 16-bit, 5000 per metre)\n";
  size_t fused = 0;
  std::printf("tandem_fuse: %s (%zu frames, %dx%d), voxel %.3f m, truncation %.3f m\n", sequence.c_str(),
              data.size(), K.width, K.height, options.voxel_size_m, options.truncation_m);
  for (size_t i = 0; i < n; i += stride) {
    auto frame = data.Load(i);
    if (!frame.ok()) {
      std::cerr << "tandem_fuse: " << frame.status().message() << "\n";
      return 1;
    }
    if (!frame->has_pose || frame->depth.empty()) {
      std::cerr << "tandem_fuse: frame " << i << " has no ground-truth pose or depth; skipped\n";
      continue;
    }
    const auto t0 = Clock::now();
    auto stats = map.Integrate(frame->depth, &frame->rgb, K, frame->T_world_cam);
    const auto t1 = Clock::now();
    if (!stats.ok()) {
      std::cerr << "tandem_fuse: frame " << i << ": " << stats.status().message() << "\n";
      return 1;
    }
    map.UpdateMesh();
    const auto t2 = Clock::now();
    t_integrate.push_back(Ms(t0, t1));
    t_mesh.push_back(Ms(t1, t2));
    ++fused;
    if (raycast_every > 0 && (fused - 1) % raycast_every == 0) {
      const auto t3 = Clock::now();
      auto r = map.Raycast(K, frame->T_world_cam);
      t_raycast.push_back(Ms(t3, Clock::now()));
      if (!r.ok()) {
        std::cerr << "tandem_fuse: ray-cast: " << r.status().message() << "\n";
        return 1;
      }
      char name[32];
      std::snprintf(name, sizeof(name), "%06zu.png", i);
      Status s = WriteDepthPng(out + "/raycast/" + name, r->depth, 5000.0);
      if (!s.ok()) {
        std::cerr << "tandem_fuse: " << s.message() << "\n";
        return 1;
      }
      char line[96];
      std::snprintf(line, sizeof(line), "%.6f %s\n", frame->timestamp, name);
      depth_list << line;
    }
    if (fused % 25 == 0 || i + stride >= n) {
      std::printf("  frame %zu/%zu: %zu blocks, integrate %.1f ms, mesh %.1f ms\n", i + 1, n, map.num_blocks(),
                  t_integrate.back(), t_mesh.back());
      std::fflush(stdout);
    }
  }
  depth_list.close();
  if (fused == 0) {
    std::cerr << "tandem_fuse: no frame had both a pose and depth\n";
    return 1;
  }
  const TriangleMesh mesh = map.ExtractMesh();
  Status s = WritePly(out + "/mesh.ply", mesh);
  if (s.ok()) s = map.Save(out + "/map.tsdf");
  if (!s.ok()) {
    std::cerr << "tandem_fuse: " << s.message() << "\n";
    return 1;
  }
  char json[1024];
  std::snprintf(json, sizeof(json),
                "{\n  \"frames_fused\": %zu,\n  \"blocks\": %zu,\n  \"voxel_bytes\": %zu,\n  \"triangles\": %zu,\n"
                "  \"voxel_size_m\": %.4f,\n  \"truncation_m\": %.4f,\n"
                "  \"integrate_ms_median\": %.3f,\n  \"mesh_ms_median\": %.3f,\n  \"raycast_ms_median\": %.3f\n}\n",
                fused, map.num_blocks(), map.voxel_bytes(), mesh.triangles.size(), options.voxel_size_m,
                options.truncation_m, Median(t_integrate), Median(t_mesh), Median(t_raycast));
  s = WriteFile(out + "/fusion.json", json);
  if (!s.ok()) {
    std::cerr << "tandem_fuse: " << s.message() << "\n";
    return 1;
  }
  std::printf("tandem_fuse: fused %zu frames into %zu blocks (%.1f MiB), %zu triangles\n", fused, map.num_blocks(),
              map.voxel_bytes() / 1048576.0, mesh.triangles.size());
  std::printf("  median per frame: integrate %.1f ms, incremental mesh %.1f ms, ray-cast %.1f ms (%d threads)\n",
              Median(t_integrate), Median(t_mesh), Median(t_raycast), ResolveThreads(options.num_threads));
  std::printf("  wrote %s/mesh.ply, map.tsdf, fusion.json, raycast/\n", out.c_str());
  return 0;
}

}  // namespace

int main(int argc, char** argv) { return Run(argc, argv); }
