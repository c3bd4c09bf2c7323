// tandem_run: the whole TANDEM pipeline in ONE process, then its evaluation.
//
//   tandem_run --dataset DIR [--out DIR] [--server-config configs/server/server.yaml]
//              [--vo-config configs/client/vo.yaml] [--depth-source cva_mvsnet|sensor]
//              [--windows all|latest] [--first N] [--last N] [--quiet]
//
// A MappingServer (server/service, the same library as tandem_server) runs
// in this process with no port; the client VO streams to it through
// grpc::Server::InProcessChannel with net::MappingClient (the code of
// tandem_client). The server predicts each keyframe window's depth with
// CVA-MVSNet (depth_source of the config; sensor depth is refused here
// because the client sends none), fuses it into its TSDF, ray-casts depth
// back to the VO and meshes. By default (--windows all) every keyframe
// window is mapped: the client feeds the VO its next frame only once the
// server has answered the newest window (PipelineSessionOptions::
// wait_for_map), so nothing is coalesced and the map does not depend on
// how fast this machine is; --windows latest runs as tandem_client does
// (frames fed regardless, latest-wins on the server: on a slow CPU most
// windows are skipped). After a tracking reset the VO starts a new map in
// its own frame and scale, which goes to a new session (<name>-N); the
// evaluation then covers every session, each map aligned on its own
// (pipeline_eval.h), and says which session each block of lines is about.
// At the end it prints, per session, against the synthetic sequence's
// ground truth (sequence.yaml folder of tandem_render_sequence):
//   - ATE of the frame trajectory after Sim(3) alignment;
//   - depth accuracy (Abs, a1, ...; TANDEM's definitions) of the MVS depth
//     as fused (confidence mask applied) and of the ray-cast depth sent back,
//     both scaled to metres with the Sim(3) scale of the ATE alignment;
//   - mesh accuracy / completion / completion ratio of the served mesh
//     (Sim(3)-aligned into the ground-truth frame) against the ground-truth
//     mesh, completion over the surface the keyframes observed; and again
//     with the rotation the position-only alignment leaves between the
//     aligned and true orientations removed (see ResidualRotation);
//   - per-stage timings: coarse tracking and the tracker per frame, BA per
//     keyframe (client); MVS features per keyframe, MVS per window, fusion,
//     meshing, Draco and ray-cast per map job (server); and the
//     keyframe-to-rendered-depth latency.
// Writes DIR/trajectory.txt (every frame; after a reset the maps' frames
// are unrelated), DIR/mesh.ply (VO frame) and DIR/mesh_aligned.ply
// (ground-truth frame) of the first session, mesh-N.ply and
// mesh_aligned-N.ply of map N, DIR/run.json (top level: the first
// session; "sessions": each) and the saved sessions under DIR/store.
#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <map>
#include <mutex>
#include <optional>
#include <string>
#include <vector>

#include <grpcpp/grpcpp.h>

#include "bench_report.h"
#include "map_config.h"
#include "pipeline_eval.h"
#include "pipeline_session.h"
#include "tandem/common/config.h"
#include "tandem/common/io.h"
#include "tandem/common/mesh.h"
#include "tandem/eval/depth_metrics.h"
#include "tandem/eval/json_writer.h"
#include "tandem/eval/mesh_metrics.h"
#include "tandem/eval/trajectory_metrics.h"
#include "tandem/service/mapping_server.h"
#include "tandem/v1/mapping.grpc.pb.h"

using namespace tandem;
namespace fs = std::filesystem;

namespace {

void Usage() {
  std::fprintf(stderr,
               "usage: tandem_run --dataset DIR [--out DIR] [--server-config FILE] [--vo-config FILE]\n"
               "                  [--depth-source cva_mvsnet|sensor] [--windows all|latest] [--first N] [--last N]\n"
               "                  [--quiet]\n"
               "  --dataset        synthetic sequence (tandem_render_sequence output: sequence.yaml, depth/, mesh.ply)\n"
               "  --out            output folder (default out/run)\n"
               "  --server-config  server preset; its depth_source, map:, mvs: and scheduler: keys are used\n"
               "                   (default configs/server/server.yaml)\n"
               "  --vo-config      client VO preset (default: the VO defaults)\n"
               "  --depth-source   overrides the preset; sensor needs a client that sends depth, so tandem_run\n"
               "                   accepts only cva_mvsnet\n"
               "  --windows        all (default): the client waits for the server's answer to each keyframe window\n"
               "                   before the next frame, so every window is mapped (evaluation); latest: frames are\n"
               "                   fed regardless and the server's latest-wins scheduling skips windows it cannot keep\n"
               "                   up with (what tandem_client does in real time)\n"
               "  --first/--last   frame range [first, last)\n");
}

struct Options {
  std::string dataset, out = "out/run", server_config = "configs/server/server.yaml", vo_config, depth_source;
  size_t first = 0, last = SIZE_MAX;
  bool quiet = false;
  bool every_window = true;  // --windows all (default) | latest
};

void JsonDepth(eval::JsonWriter& j, const char* key, const eval::DepthMetricsAccumulator& acc) {
  j.Key(key);
  j.BeginObject();
  const eval::DepthMetrics m = acc.num_images() ? acc.MeanOverImages() : eval::DepthMetrics{};
  j.Key("images"); j.Value(double(acc.num_images()));
  j.Key("abs_cm"); j.Value(m.abs_cm());
  j.Key("abs_rel"); j.Value(m.abs_rel);
  j.Key("a1"); j.Value(m.a1);
  j.Key("a2"); j.Value(m.a2);
  j.Key("a3"); j.Value(m.a3);
  j.Key("d1"); j.Value(m.d1);
  j.EndObject();
}

int Fail(const std::string& what) {
  std::fprintf(stderr, "tandem_run: %s\n", what.c_str());
  return 1;
}

}  // namespace

int main(int argc, char** argv) {
  std::setvbuf(stdout, nullptr, _IOLBF, 0);  // line by line into logs and tee
  Options o;
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    auto next = [&]() -> std::string {
      if (i + 1 >= argc) {
        std::fprintf(stderr, "tandem_run: %s needs a value\n", a.c_str());
        std::exit(2);
      }
      return argv[++i];
    };
    try {
      if (a == "--dataset") o.dataset = next();
      else if (a == "--out") o.out = next();
      else if (a == "--server-config") o.server_config = next();
      else if (a == "--vo-config") o.vo_config = next();
      else if (a == "--depth-source") o.depth_source = next();
      else if (a == "--first") o.first = std::stoul(next());
      else if (a == "--last") o.last = std::stoul(next());
      else if (a == "--quiet") o.quiet = true;
      else if (a == "--windows") {
        const std::string v = next();
        if (v != "all" && v != "latest") {
          std::fprintf(stderr, "tandem_run: --windows %s: expected all or latest\n", v.c_str());
          return 2;
        }
        o.every_window = v == "all";
      }
      else if (a == "--help" || a == "-h") {
        Usage();
        return 0;
      } else {
        std::fprintf(stderr, "tandem_run: unknown argument %s\n", a.c_str());
        Usage();
        return 2;
      }
    } catch (const std::exception&) {
      std::fprintf(stderr, "tandem_run: bad value for %s\n", a.c_str());
      return 2;
    }
  }
  if (o.dataset.empty()) {
    Usage();
    return 2;
  }

  // ---- configuration ----
  service::ServerOptions so;
  so.store_dir = (fs::path(o.out) / "store").string();
  so.log_events = !o.quiet;
  {
    auto cfg = ConfigReader::FromFile(o.server_config);
    if (!cfg.ok()) return Fail(cfg.status().ToString());
    Status s = apps::ReadMapConfig(*cfg, &so.map);
    if (s.ok()) s = apps::ReadSchedulerConfig(*cfg, &so.scheduler);
    if (!s.ok()) return Fail(s.ToString());
  }
  if (!o.depth_source.empty()) {
    auto kind = service::ParseDepthSourceKind(o.depth_source);
    if (!kind.ok()) return Fail("--depth-source: " + kind.status().message());
    so.map.depth_source = *kind;
  }
  if (so.map.depth_source != service::DepthSourceKind::kCvaMvsNet) {
    return Fail("depth_source must be cva_mvsnet: tandem_run's client sends no sensor depth (use tandem_client "
                "--send-depth with tandem_server for sensor depth)");
  }
  auto vo_cfg = vo::app::LoadRunConfig(o.vo_config);
  if (!vo_cfg.ok()) return Fail(vo_cfg.status().ToString());
  if (o.quiet) vo_cfg->vo.verbose = false;
  auto ds = OpenDataset(o.dataset);
  if (!ds.ok()) return Fail(ds.status().ToString());
  std::shared_ptr<const Dataset> dataset(std::move(*ds));
  std::error_code ec;
  fs::create_directories(o.out, ec);
  if (ec) return Fail("cannot create " + o.out + ": " + ec.message());

  apps::FusedDepthLog fused;
  so.map.depth_observer = fused.Observer();

  // ---- the pipeline ----
  service::MappingServer server(so);
  if (Status s = server.Start(""); !s.ok()) return Fail(s.ToString());
  std::printf("tandem_run: one process: %s\n", server.pipeline_description().c_str());
  std::fflush(stdout);
  apps::PipelineSessionOptions po;
  po.channel = server.InProcessChannel();
  po.vo = *vo_cfg;
  po.first = o.first;
  po.last = o.last;
  po.keep_rendered_depth = true;
  po.wait_for_map = o.every_window;
  auto run = apps::RunPipelineSession(*dataset, po);
  if (!run.ok()) return Fail(run.status().ToString());
  const size_t num_maps = run->maps.size();

  // Per session (one per VO map): its stage totals, and its served mesh as a
  // viewer downloads it (mesh.ply for the first, mesh-N.ply for map N).
  service::StageTotals totals;
  std::vector<TriangleMesh> meshes(num_maps);
  std::vector<std::string> mesh_files(num_maps);
  for (size_t k = 0; k < num_maps; ++k) {
    const net::SessionCredentials& c = run->maps[k].credentials;
    if (c.session_id.empty()) continue;
    auto t = server.SessionStageTotals(c.session_id);
    if (!t.ok()) return Fail(t.status().ToString());
    apps::AddStageTotals(*t, &totals);
    auto stub = v1::Mapping::NewStub(po.channel);
    grpc::ClientContext ctx;
    ctx.AddMetadata("tandem-session-token", c.viewer_token);
    v1::DownloadMeshRequest req;
    req.set_session_id(c.session_id);
    req.set_format(v1::DownloadMeshRequest::FORMAT_PLY);
    v1::MeshFile file;
    grpc::Status st = stub->DownloadMesh(&ctx, req, &file);
    if (!st.ok()) return Fail("DownloadMesh of session " + c.session_id + ": " + st.error_message());
    mesh_files[k] = k == 0 ? "mesh.ply" : "mesh-" + std::to_string(k + 1) + ".ply";
    const std::string path = (fs::path(o.out) / mesh_files[k]).string();
    if (Status w = WriteFile(path, file.data()); !w.ok()) return Fail(w.ToString());
    if (file.triangles() > 0) {
      auto read = ReadPly(path);
      if (!read.ok()) return Fail(read.status().ToString());
      meshes[k] = std::move(*read);
    }
  }
  server.Shutdown();  // saves the sessions under out/store
  if (Status w = WriteTumTrajectory((fs::path(o.out) / "trajectory.txt").string(), run->trajectory); !w.ok()) {
    return Fail(w.ToString());
  }

  // ---- evaluation, map by map ----
  std::string sessions_line;
  for (size_t k = 0; k < num_maps; ++k) {
    sessions_line += (k ? ", " : "") + (run->maps[k].credentials.session_id.empty()
                                            ? std::string("(none)")
                                            : run->maps[k].credentials.session_id);
  }
  std::printf("\n== tandem_run: %zu frames of %s, %zu keyframes, %.1f s (%.2f frames/s end to end)\n",
              run->frames_fed, o.dataset.c_str(), run->keyframe_frame.size(), run->wall_s,
              double(run->frames_fed) / std::max(1e-9, run->wall_s));
  if (num_maps == 1) {
    std::printf("evaluated: session %s, the whole run (no VO reset)\n", sessions_line.c_str());
  } else {
    std::printf("evaluated: all %zu sessions (%s): the VO reset %zu time%s and each map went to a session of its own "
                "(<name>-N) in its own frame and scale, so each is aligned to the ground truth and evaluated on its "
                "own\n",
                num_maps, sessions_line.c_str(), num_maps - 1, num_maps == 2 ? "" : "s");
  }
  const std::string gt_mesh_path = (fs::path(o.dataset) / "mesh.ply").string();
  std::optional<TriangleMesh> gt_mesh;
  if (fs::exists(gt_mesh_path)) {
    auto read = ReadPly(gt_mesh_path);
    if (read.ok()) gt_mesh = std::move(*read);
    else std::printf("mesh: cannot read %s: %s\n", gt_mesh_path.c_str(), read.status().message().c_str());
  } else {
    std::printf("mesh: no ground-truth mesh at %s\n", gt_mesh_path.c_str());
  }
  std::vector<apps::MapEvaluation> evals;
  std::vector<std::string> aligned_files;
  for (size_t k = 0; k < num_maps; ++k) {
    const std::string& id = run->maps[k].credentials.session_id;
    std::printf("evaluating map %zu of %zu (its mesh: %zu triangles) ...\n", k + 1, num_maps, meshes[k].triangles.size());
    evals.push_back(apps::EvaluateMap(*dataset, *run, k, fused.Of(id), meshes[k], gt_mesh ? &*gt_mesh : nullptr));
    apps::PrintMapEvaluation(evals.back(), num_maps);
    if (evals.back().mesh) {
      aligned_files.push_back(k == 0 ? "mesh_aligned.ply" : "mesh_aligned-" + std::to_string(k + 1) + ".ply");
      (void)WritePly((fs::path(o.out) / aligned_files.back()).string(), evals.back().mesh_aligned);
    }
  }
  if (num_maps > 1) {
    const apps::CombinedAte all = apps::CombineAte(evals);
    std::printf("all %zu sessions: ATE rmse %.4f m over %zu frames of %zu maps (each aligned on its own); %zu of %zu "
                "tracked frames went to maps after the first\n",
                num_maps, all.rmse_m, all.frames, all.maps, run->trajectory.size() - run->maps[0].trajectory.size(),
                run->trajectory.size());
  }

  // ---- timings ----
  const service::StageTotals& t = totals;
  std::printf("per-stage timings (wall clock, this machine; server stages run concurrently with the VO%s):\n",
              num_maps > 1 ? "; summed over the sessions" : "");
  apps::PrintStageTable(t, run->vo);
  const net::ClientStats& c = run->client;
  std::string windows_note = o.every_window ? "--windows all: the client waited " +
                                                   std::to_string(std::lround(run->map_wait_s * 1e3)) +
                                                   " ms for the server's answers"
                                             : "--windows latest: latest wins";
  if (run->map_wait_timeouts > 0) windows_note += ", " + std::to_string(run->map_wait_timeouts) + " waits timed out";
  std::printf("keyframe -> rendered depth latency: p50 %.0f ms  p95 %.0f ms (%zu depths); windows fused %llu, "
              "skipped %llu, errors %llu (%s); Draco %.2f bytes/triangle; up %.2f MB, down %.2f MB\n",
              bench::Percentile(run->latency_ms, 50), bench::Percentile(run->latency_ms, 95), run->latency_ms.size(),
              (unsigned long long)c.fused, (unsigned long long)c.skipped, (unsigned long long)c.errors,
              windows_note.c_str(), t.draco_triangles ? double(t.draco_bytes) / double(t.draco_triangles) : 0.0,
              c.bytes_up / 1e6, c.bytes_down / 1e6);
  if (!c.last_error.empty()) std::printf("last error reported to the client: %s\n", c.last_error.c_str());

  // ---- run.json ----
  // The top-level metrics are the first session's (the whole run without a
  // VO reset); "sessions" has every session's.
  auto json_map = [&](eval::JsonWriter& j, const apps::MapEvaluation& e) {
    j.Key("session_id"); j.Value(e.session_id);
    j.Key("frames_tracked"); j.Value(double(e.frames));
    j.Key("ate_rmse_m"); j.Value(e.trajectory ? e.trajectory->ate.translation_m.rmse : -1.0);
    j.Key("sim3_scale"); j.Value(e.scale);
    JsonDepth(j, "mvs_depth", e.mvs_depth);
    JsonDepth(j, "raycast_depth", e.raycast_depth);
    j.Key("mesh_triangles"); j.Value(double(e.mesh_triangles));
    j.Key("mesh_accuracy_m"); j.Value(e.mesh ? e.mesh->accuracy_m : -1.0);
    j.Key("mesh_completion_m"); j.Value(e.mesh ? e.mesh->completion_m : -1.0);
    j.Key("mesh_completion_ratio"); j.Value(e.mesh ? e.mesh->completion_ratio : -1.0);
    j.Key("alignment_rotation_residual_deg"); j.Value(e.residual.angle_deg);
    j.Key("mesh_accuracy_refined_alignment_m"); j.Value(e.mesh_refined ? e.mesh_refined->accuracy_m : -1.0);
    j.Key("mesh_completion_ratio_refined_alignment"); j.Value(e.mesh_refined ? e.mesh_refined->completion_ratio : -1.0);
  };
  eval::JsonWriter j;
  j.BeginObject();
  j.Key("frames"); j.Value(double(run->frames_fed));
  j.Key("keyframes"); j.Value(double(run->keyframe_frame.size()));
  j.Key("wall_s"); j.Value(run->wall_s);
  json_map(j, evals.front());
  j.Key("sessions_evaluated"); j.Value(double(evals.size()));
  j.Key("sessions");
  j.BeginArray();
  for (const apps::MapEvaluation& e : evals) {
    j.BeginObject();
    json_map(j, e);
    j.EndObject();
  }
  j.EndArray();
  j.Key("latency_p50_ms"); j.Value(bench::Percentile(run->latency_ms, 50));
  j.Key("latency_p95_ms"); j.Value(bench::Percentile(run->latency_ms, 95));
  j.Key("fused"); j.Value(double(c.fused));
  j.Key("skipped"); j.Value(double(c.skipped));
  j.Key("depths_received"); j.Value(double(c.depths_received));
  j.Key("windows"); j.Value(o.every_window ? "all" : "latest");
  j.Key("map_wait_s"); j.Value(run->map_wait_s);
  j.EndObject();
  (void)WriteFile((fs::path(o.out) / "run.json").string(), j.str());
  std::string files = "trajectory.txt";
  for (size_t k = 0; k < num_maps; ++k) {
    if (!mesh_files[k].empty()) files += ", " + mesh_files[k];
  }
  for (const std::string& f : aligned_files) files += ", " + f;
  std::printf("files: %s/{%s, run.json, store/}\n", o.out.c_str(), files.c_str());
  return 0;
}
