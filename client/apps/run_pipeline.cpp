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
// windows are skipped). At the end it prints, against the synthetic
// sequence's ground truth (sequence.yaml folder of tandem_render_sequence):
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
// Writes DIR/trajectory.txt, DIR/mesh.ply (VO frame), DIR/mesh_aligned.ply
// (ground-truth frame), DIR/run.json and the saved session under DIR/store.
#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <map>
#include <mutex>
#include <string>
#include <vector>

#include <grpcpp/grpcpp.h>

#include "bench_report.h"
#include "map_config.h"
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

struct FusedDepth {
  uint64_t keyframe_id = 0;
  DepthMap depth;  // VO scale, confidence mask applied
  PinholeCamera camera;
};


// The ATE's Sim(3) aligns positions only; along a short, nearly straight
// path the rotation about the path is barely determined by them, and a
// mesh evaluated through that alignment carries its error (demo, 90
// frames: 0.9 degrees, 6 cm at 4 m; mesh accuracy 15.8 cm with it, 15.3
// without). This is the mean rotation left between the aligned
// estimate's orientations and the ground truth's, and an alignment with
// that rotation removed (about the ground-truth centroid of the frames).
struct OrientationResidual {
  double angle_deg = 0;
  Sim3 refined;  // T_gt_vo with the residual rotation applied
  size_t frames = 0;
};
OrientationResidual ResidualRotation(const Trajectory& gt, const Trajectory& est, const Sim3& T_gt_vo) {
  OrientationResidual r;
  r.refined = T_gt_vo;
  std::map<long long, const SE3*> by_time;
  for (const StampedPose& p : gt) by_time[std::llround(p.timestamp * 1e6)] = &p.T_world_cam;
  Eigen::Vector4d sum = Eigen::Vector4d::Zero();
  Vec3 centroid = Vec3::Zero();
  for (const StampedPose& p : est) {
    auto it = by_time.find(std::llround(p.timestamp * 1e6));
    if (it == by_time.end()) continue;
    const Eigen::Quaterniond q = it->second->quaternion() * (T_gt_vo.quaternion() * p.T_world_cam.quaternion()).inverse();
    Eigen::Vector4d v = q.coeffs();
    if (sum.dot(v) < 0) v = -v;  // one hemisphere
    sum += v;
    centroid += it->second->translation();
    ++r.frames;
  }
  if (r.frames == 0 || sum.norm() == 0) return r;
  centroid /= double(r.frames);
  sum.normalize();
  const Eigen::Quaterniond mean(sum(3), sum(0), sum(1), sum(2));  // coeffs() is x y z w
  r.angle_deg = Eigen::AngleAxisd(mean).angle() * 180.0 / M_PI;
  const SE3 about_centroid(mean, centroid - mean * centroid);
  r.refined = Sim3(1.0, about_centroid) * T_gt_vo;
  return r;
}

void PrintDepth(const char* what, const eval::DepthMetricsAccumulator& acc) {
  if (acc.num_images() == 0) {
    std::printf("  %-34s no images\n", what);
    return;
  }
  const eval::DepthMetrics m = acc.MeanOverImages();
  std::printf("  %-34s %4zu images  Abs %6.2f cm  abs-rel %.3f  a1 %5.1f %%  a2 %5.1f %%  d1 %5.1f %%\n", what,
              acc.num_images(), m.abs_cm(), m.abs_rel, 100 * m.a1, 100 * m.a2, 100 * m.d1);
}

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
  const PinholeCamera& K = dataset->camera();
  std::error_code ec;
  fs::create_directories(o.out, ec);
  if (ec) return Fail("cannot create " + o.out + ": " + ec.message());

  std::mutex fused_mutex;
  std::vector<FusedDepth> fused;
  so.map.depth_observer = [&](const std::string&, uint64_t id, const DepthMap& d, const PinholeCamera& camera,
                              const SE3&) {
    std::lock_guard<std::mutex> lock(fused_mutex);
    for (FusedDepth& f : fused) {
      // A reference's pixels confirmed one window later join its depth.
      if (f.keyframe_id != id || f.depth.size() != d.size()) continue;
      for (size_t p = 0; p < d.size(); ++p) {
        if (IsValidDepth(d.data()[p])) f.depth.data()[p] = d.data()[p];
      }
      return;
    }
    fused.push_back({id, d, camera});
  };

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
  auto totals = server.SessionStageTotals(run->session_id);
  if (!totals.ok()) return Fail(totals.status().ToString());

  // The served mesh, as a viewer downloads it.
  TriangleMesh mesh;
  {
    auto stub = v1::Mapping::NewStub(po.channel);
    grpc::ClientContext ctx;
    ctx.AddMetadata("tandem-session-token", run->credentials.viewer_token);
    v1::DownloadMeshRequest req;
    req.set_session_id(run->session_id);
    req.set_format(v1::DownloadMeshRequest::FORMAT_PLY);
    v1::MeshFile file;
    grpc::Status st = stub->DownloadMesh(&ctx, req, &file);
    if (!st.ok()) return Fail("DownloadMesh: " + st.error_message());
    const std::string path = (fs::path(o.out) / "mesh.ply").string();
    if (Status w = WriteFile(path, file.data()); !w.ok()) return Fail(w.ToString());
    if (file.triangles() > 0) {
      auto read = ReadPly(path);
      if (!read.ok()) return Fail(read.status().ToString());
      mesh = std::move(*read);
    }
  }
  server.Shutdown();  // saves the session under out/store
  if (Status w = WriteTumTrajectory((fs::path(o.out) / "trajectory.txt").string(), run->trajectory); !w.ok()) {
    return Fail(w.ToString());
  }

  // ---- evaluation ----
  const size_t end = std::min(o.last, dataset->size());
  std::printf("\n== tandem_run: %zu frames of %s, %zu keyframes, %.1f s (%.2f frames/s end to end)\n",
              run->frames_fed, o.dataset.c_str(), run->keyframe_frame.size(), run->wall_s,
              double(run->frames_fed) / std::max(1e-9, run->wall_s));
  Trajectory gt;
  for (const auto& p : dataset->ground_truth()) {
    if (p.timestamp >= dataset->timestamp(o.first) - 1e-9 && p.timestamp <= dataset->timestamp(end - 1) + 1e-9) {
      gt.push_back(p);
    }
  }
  auto traj = eval::EvaluateTrajectory(gt, run->trajectory);
  double scale = 0;
  Sim3 T_gt_vo;
  OrientationResidual residual;
  if (traj.ok()) {
    T_gt_vo = traj->ate.T_ref_est;
    scale = T_gt_vo.scale();
    std::printf("trajectory: ATE (Sim(3)) rmse %.4f m  mean %.4f m  max %.4f m over %zu frames (scale %.4f)\n",
                traj->ate.translation_m.rmse, traj->ate.translation_m.mean, traj->ate.translation_m.max,
                traj->ate.translation_m.count, scale);
    residual = ResidualRotation(gt, run->trajectory, T_gt_vo);
    std::printf("trajectory: orientations after that alignment differ from the ground truth's by %.2f deg on average "
                "(the position-only Sim(3) leaves the rotation about a short path loose)\n",
                residual.angle_deg);
  } else {
    std::printf("trajectory: no ATE: %s\n", traj.status().message().c_str());
  }

  eval::DepthMetricsAccumulator mvs_acc, cast_acc;
  std::vector<eval::DepthView> views;
  if (scale > 0) {
    eval::DepthEvalOptions de;
    de.scaling = eval::DepthScaling::kGiven;
    de.scale = scale;
    std::map<size_t, DepthMap> gt_cache;
    auto gt_depth = [&](uint64_t kf, const DepthMap** out) -> bool {
      auto f = run->keyframe_frame.find(kf);
      if (f == run->keyframe_frame.end()) return false;
      auto it = gt_cache.find(f->second);
      if (it == gt_cache.end()) {
        auto frame = dataset->Load(f->second);
        if (!frame.ok() || frame->depth.empty()) return false;
        if (frame->has_pose) views.push_back({K, frame->T_world_cam, frame->depth});
        it = gt_cache.emplace(f->second, std::move(frame->depth)).first;
      }
      *out = &it->second;
      return true;
    };
    for (const FusedDepth& f : fused) {
      const DepthMap* g = nullptr;
      if (!gt_depth(f.keyframe_id, &g)) continue;
      auto m = eval::ComputeDepthMetrics(bench::ResampleToCamera(*g, K, f.camera), f.depth, de);
      if (m.ok()) mvs_acc.Add(*m);
    }
    for (const apps::RenderedSample& r : run->rendered) {
      const DepthMap* g = nullptr;
      if (!gt_depth(r.keyframe_id, &g)) continue;
      auto m = eval::ComputeDepthMetrics(*g, r.depth, de);
      if (m.ok()) cast_acc.Add(*m);
    }
  }
  std::printf("depth vs the renderer's ground truth (VO depth x the Sim(3) scale):\n");
  PrintDepth("MVS depth as fused (conf. masked)", mvs_acc);
  PrintDepth("ray-cast depth sent to the client", cast_acc);

  std::printf("mesh: evaluating %zu triangles against %s ...\n", mesh.triangles.size(), "the ground-truth mesh");
  std::optional<eval::MeshMetrics> mesh_metrics, refined_metrics;
  const std::string gt_mesh_path = (fs::path(o.dataset) / "mesh.ply").string();
  if (scale > 0 && !mesh.triangles.empty() && fs::exists(gt_mesh_path)) {
    auto gt_mesh = ReadPly(gt_mesh_path);
    auto evaluate = [&](const Sim3& T, const char* file) -> std::optional<eval::MeshMetrics> {
      TriangleMesh aligned = mesh;
      for (auto& v : aligned.vertices) v = (T * v.cast<double>()).cast<float>();
      if (file != nullptr) (void)WritePly((fs::path(o.out) / file).string(), aligned);
      // A fixed sample budget keeps the evaluation to seconds on 2 cores
      // (about 1 sample per 2 cm^2 of a 6 x 6 m room).
      eval::MeshEvalOptions me;
      me.sampling.target_count = 300000;
      auto m = eval::EvaluateMesh(*gt_mesh, aligned, me, views.empty() ? nullptr : &views);
      if (!m.ok()) {
        std::printf("mesh: %s\n", m.status().message().c_str());
        return std::nullopt;
      }
      return *m;
    };
    if (gt_mesh.ok()) {
      mesh_metrics = evaluate(T_gt_vo, "mesh_aligned.ply");
      if (residual.frames > 0) refined_metrics = evaluate(residual.refined, nullptr);
    }
  }
  if (mesh_metrics) {
    std::printf("mesh vs ground truth (%zu triangles, Sim(3)-aligned): accuracy %.2f cm  completion %.2f cm  "
                "completion ratio (< %.0f cm) %.1f %%\n",
                mesh.triangles.size(), 100 * mesh_metrics->accuracy_m, 100 * mesh_metrics->completion_m,
                100 * mesh_metrics->threshold_m, 100 * mesh_metrics->completion_ratio);
    if (refined_metrics) {
      std::printf("  with the alignment's %.2f deg rotation residual removed: accuracy %.2f cm  completion %.2f cm  "
                  "completion ratio %.1f %%\n",
                  residual.angle_deg, 100 * refined_metrics->accuracy_m, 100 * refined_metrics->completion_m,
                  100 * refined_metrics->completion_ratio);
    }
  } else {
    std::printf("mesh: %zu triangles; no evaluation (needs the ATE scale and %s)\n", mesh.triangles.size(),
                gt_mesh_path.c_str());
  }

  // ---- timings ----
  const service::StageTotals& t = *totals;
  std::printf("per-stage timings (wall clock, this machine; server stages run concurrently with the VO):\n");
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
  eval::JsonWriter j;
  j.BeginObject();
  j.Key("frames"); j.Value(double(run->frames_fed));
  j.Key("keyframes"); j.Value(double(run->keyframe_frame.size()));
  j.Key("wall_s"); j.Value(run->wall_s);
  j.Key("ate_rmse_m"); j.Value(traj.ok() ? traj->ate.translation_m.rmse : -1.0);
  j.Key("sim3_scale"); j.Value(scale);
  JsonDepth(j, "mvs_depth", mvs_acc);
  JsonDepth(j, "raycast_depth", cast_acc);
  j.Key("mesh_triangles"); j.Value(double(mesh.triangles.size()));
  j.Key("mesh_accuracy_m"); j.Value(mesh_metrics ? mesh_metrics->accuracy_m : -1.0);
  j.Key("mesh_completion_m"); j.Value(mesh_metrics ? mesh_metrics->completion_m : -1.0);
  j.Key("mesh_completion_ratio"); j.Value(mesh_metrics ? mesh_metrics->completion_ratio : -1.0);
  j.Key("alignment_rotation_residual_deg"); j.Value(residual.angle_deg);
  j.Key("mesh_accuracy_refined_alignment_m"); j.Value(refined_metrics ? refined_metrics->accuracy_m : -1.0);
  j.Key("mesh_completion_ratio_refined_alignment"); j.Value(refined_metrics ? refined_metrics->completion_ratio : -1.0);
  j.Key("latency_p50_ms"); j.Value(bench::Percentile(run->latency_ms, 50));
  j.Key("latency_p95_ms"); j.Value(bench::Percentile(run->latency_ms, 95));
  j.Key("fused"); j.Value(double(c.fused));
  j.Key("skipped"); j.Value(double(c.skipped));
  j.Key("depths_received"); j.Value(double(c.depths_received));
  j.Key("windows"); j.Value(o.every_window ? "all" : "latest");
  j.Key("map_wait_s"); j.Value(run->map_wait_s);
  j.EndObject();
  (void)WriteFile((fs::path(o.out) / "run.json").string(), j.str());
  std::printf("files: %s/{trajectory.txt, mesh.ply, mesh_aligned.ply, run.json, store/}\n", o.out.c_str());
  return 0;
}
