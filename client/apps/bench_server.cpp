// tandem_bench_server: the mapping server under load, without the VO.
//
//   tandem_bench_server [--dataset DIR | --seed N] [--frames N] [--sessions 1,2,4,8] [--fps F]
//                       [--keyframe-every K] [--window W] [--server-config FILE]
//                       [--depth-source cva_mvsnet|sensor] [--map-device auto|cpu|cuda]
//                       [--mvs-device auto|cpu|cuda[:N]] [--workers N] [--max-p95-ms MS] [--max-skip R]
//                       [--eval-samples N] [--store DIR]
//
// For each session count N, one MappingServer (the tandem_server library)
// listens on 127.0.0.1 (TCP) in this process and N clients
// (net::MappingClient, the code of tandem_client) each stream the same
// synthetic sequence (tandem_render_sequence output, or rendered here) at
// once: every K-th frame, at --fps frames per second, becomes a keyframe
// sent with its GROUND-TRUTH pose, followed by the marginalisation notice of
// the keyframe that leaves the W-keyframe window and the window update
// (member ids and poses, oldest first), in the order the VO link sends them.
// With exact poses the numbers measure the server alone. Printed per N: the
// per-stage server table (summed over sessions), the accuracy of the depth
// as fused (confidence mask applied) and of the ray-cast depth sent back,
// against the renderer's depth (abs-rel, a1, d1), and of each session's
// final mesh (DownloadMesh, as a viewer downloads it) against the
// ground-truth mesh (accuracy, completion over the observed surface,
// completion ratio < 5 cm); then the load table shared with
// tandem_bench_service (bench_report.h) and an accuracy row per N.
// Progress goes to stderr.
#include <atomic>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <map>
#include <memory>
#include <mutex>
#include <string>
#include <thread>
#include <vector>

#include <grpcpp/grpcpp.h>
#include <unistd.h>

#include "bench_report.h"
#include "map_config.h"
#include "tandem/common/config.h"
#include "tandem/common/crash_report.h"
#include "tandem/common/io.h"
#include "tandem/common/mesh.h"
#include "tandem/dataset/dataset.h"
#include "tandem/eval/depth_metrics.h"
#include "tandem/eval/mesh_metrics.h"
#include "tandem/net/mapping_client.h"
#include "tandem/render/sequence.h"
#include "tandem/service/mapping_server.h"
#include "tandem/v1/mapping.grpc.pb.h"

using namespace tandem;
namespace fs = std::filesystem;
using Clock = std::chrono::steady_clock;

namespace {

constexpr const char* kName = "tandem_bench_server";

void Usage() {
  std::fprintf(
      stderr,
      "usage: tandem_bench_server [--dataset DIR | --seed N] [--frames N] [--sessions 1,2,4,8] [--fps F]\n"
      "                           [--keyframe-every K] [--window W] [--server-config FILE]\n"
      "                           [--depth-source cva_mvsnet|sensor] [--map-device auto|cpu|cuda]\n"
      "                           [--mvs-device auto|cpu|cuda[:N]] [--workers N] [--max-p95-ms MS]\n"
      "                           [--max-skip R] [--eval-samples N] [--store DIR]\n"
      "  --dataset         synthetic sequence (tandem_render_sequence output: sequence.yaml, depth/, mesh.ply)\n"
      "  --seed            without --dataset: render this seed here (default 1; clean preset, 640x480)\n"
      "  --frames          frames to use (default: all of --dataset; 120 rendered)\n"
      "  --sessions        session counts to run, one after the other (default 1,2,4,8)\n"
      "  --fps             frames per second each client goes through (default 10; 0 = as fast as possible)\n"
      "  --keyframe-every  every K-th frame is a keyframe (default 4)\n"
      "  --window          keyframes in the window the client sends (default 7, as the VO)\n"
      "  --server-config   server preset: depth_source, map:, mvs:, scheduler: (default configs/server/server.yaml)\n"
      "  --depth-source    overrides the preset; sensor sends the renderer's depth with each keyframe\n"
      "  --map-device      overrides map.device (TSDF on CUDA or the CPU)\n"
      "  --mvs-device      overrides mvs.device (CVA-MVSNet on CUDA or the CPU)\n"
      "  --workers         overrides scheduler.num_workers (map jobs run in parallel)\n"
      "  --max-p95-ms      real-time bound on the keyframe -> rendered depth p95 (default 3000)\n"
      "  --max-skip        real-time bound on the share of windows skipped (default 0.5)\n"
      "  --eval-samples    surface samples per mesh for the mesh metrics (default 300000; 0 = no mesh metrics)\n"
      "  --store           where the server saves sessions (default: a temporary folder, removed at the end)\n");
}

struct Options {
  std::string dataset, server_config = "configs/server/server.yaml", depth_source, map_device, mvs_device, store;
  uint64_t seed = 1;
  bool seed_given = false;
  long frames = -1;
  std::vector<int> sessions = {1, 2, 4, 8};
  double fps = 10;
  int keyframe_every = 4, window = 7, workers = 0;
  long eval_samples = 300000;
  bench::RealTimeCriteria criteria;
};

int Fail(const std::string& what, int code = 1) {
  std::fprintf(stderr, "%s: %s\n", kName, what.c_str());
  return code;
}

// A keyframe of the sequence as every client sends it (images shared).
struct KeyframeData {
  uint64_t id = 0;
  size_t frame = 0;
  double timestamp = 0;
  SE3 T_world_cam;
  std::shared_ptr<const ImageRgb> rgb;
  std::shared_ptr<const DepthMap> depth;  // the renderer's depth (metres)
  double mean_depth = 0;                  // stands in for the VO's mean sparse depth
};

struct RenderedSample {
  uint64_t keyframe_id = 0;
  DepthMap depth;
};

// What one client recorded.
struct SessionRun {
  Status status;
  net::SessionCredentials credentials;
  net::ClientStats client;
  std::vector<double> latency_ms;
  std::vector<RenderedSample> rendered;
  size_t frames_fed = 0;
  double feed_wall_s = 0, wall_s = 0;
  std::atomic<size_t> progress_frames{0};
  std::atomic<bool> done{false};
};

struct FeedOptions {
  std::string address;
  PinholeCamera camera;
  size_t frames = 0;
  double fps = 0;
  int keyframe_every = 1, window = 7;
  bool send_depth = false;
};

// One client: opens a session and streams keyframes, marginalisation notices
// and windows at the feed rate, as the VO link does, then finishes the stream.
void RunClient(const FeedOptions& o, const std::vector<KeyframeData>& keyframes, int index, SessionRun* run) {
  const auto t0 = Clock::now();
  auto fail = [&](const Status& s) {
    run->status = s;
    run->done = true;
  };
  net::ClientOptions co;
  co.server_address = o.address;
  co.client_name = "bench_server " + std::to_string(index);
  auto created = net::MappingClient::Create(co, o.camera);
  if (!created.ok()) return fail(created.status());
  std::unique_ptr<net::MappingClient> client = std::move(*created);
  if (Status s = client->Open(); !s.ok()) return fail(s);
  run->credentials = client->credentials();
  std::mutex mutex;  // guards keyframe_time and run->latency_ms / rendered
  std::map<uint64_t, Clock::time_point> keyframe_time;
  client->SetDepthCallback([&](uint64_t id, const SE3&, DepthMap depth) {
    std::lock_guard<std::mutex> lock(mutex);
    auto it = keyframe_time.find(id);
    if (it != keyframe_time.end()) {
      run->latency_ms.push_back(std::chrono::duration<double, std::milli>(Clock::now() - it->second).count());
      keyframe_time.erase(it);
    }
    run->rendered.push_back({id, std::move(depth)});
  });
  client->Start();

  std::vector<net::WindowMemberPose> window;
  size_t next_keyframe = 0;
  for (size_t i = 0; i < o.frames; ++i) {
    if (o.fps > 0) {
      std::this_thread::sleep_until(
          t0 + std::chrono::duration_cast<Clock::duration>(std::chrono::duration<double>(double(i) / o.fps)));
    }
    run->progress_frames = i + 1;
    if (i % size_t(o.keyframe_every) != 0 || next_keyframe >= keyframes.size()) continue;
    const KeyframeData& k = keyframes[next_keyframe++];
    net::KeyframeUpload up;
    up.id = k.id;
    up.timestamp = k.timestamp;
    up.image = k.rgb;
    up.T_world_cam = k.T_world_cam;
    up.mean_sparse_depth = k.mean_depth;
    if (o.send_depth) up.sensor_depth = k.depth;
    {
      std::lock_guard<std::mutex> lock(mutex);
      keyframe_time[k.id] = Clock::now();
    }
    client->AddKeyframe(std::move(up));
    window.push_back({k.id, k.T_world_cam, 0.0, 0.0});
    if (int(window.size()) > o.window) {
      client->Marginalize({window.front().keyframe_id});
      window.erase(window.begin());
    }
    client->UpdateWindow(window);
  }
  run->frames_fed = o.frames;
  run->feed_wall_s = std::chrono::duration<double>(Clock::now() - t0).count();
  Status finished = client->Finish(600);
  run->wall_s = std::chrono::duration<double>(Clock::now() - t0).count();
  run->client = client->stats();
  client.reset();  // joins the stream threads before the callback's captures go
  if (!finished.ok()) {
    run->status = Status(finished.code(), "session " + run->credentials.session_id + ": " + finished.message());
  }
  run->done = true;
}

// The session's whole mesh as a viewer downloads it (DownloadMesh, PLY),
// through `scratch` (a file path).
StatusOr<TriangleMesh> FetchMesh(const std::string& address, const net::SessionCredentials& c,
                                 const std::string& scratch) {
  grpc::ChannelArguments args;
  args.SetMaxReceiveMessageSize(-1);
  auto stub = v1::Mapping::NewStub(grpc::CreateCustomChannel(address, grpc::InsecureChannelCredentials(), args));
  grpc::ClientContext ctx;
  ctx.AddMetadata("tandem-session-token", c.viewer_token);
  ctx.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(120));
  v1::DownloadMeshRequest req;
  req.set_session_id(c.session_id);
  req.set_format(v1::DownloadMeshRequest::FORMAT_PLY);
  v1::MeshFile file;
  grpc::Status st = stub->DownloadMesh(&ctx, req, &file);
  if (!st.ok()) return Internal("DownloadMesh of session " + c.session_id + ": " + st.error_message());
  if (file.triangles() == 0) return TriangleMesh{};
  TANDEM_RETURN_IF_ERROR(WriteFile(scratch, file.data()));
  auto mesh = ReadPly(scratch);
  std::error_code ec;
  fs::remove(scratch, ec);
  return mesh;
}

struct FusedDepth {
  uint64_t keyframe_id = 0;
  DepthMap depth;
  PinholeCamera camera;
};

struct AccuracyRow {
  int sessions = 0;
  eval::DepthMetrics fused{}, cast{};
  size_t fused_images = 0, cast_images = 0;
  double mesh_accuracy_m = -1, mesh_completion_m = -1, mesh_ratio = -1;
  size_t meshes = 0;
  double triangles = 0;
};

void PrintDepthLine(const char* what, const eval::DepthMetricsAccumulator& acc) {
  if (acc.num_images() == 0) {
    std::printf("  %-34s no images\n", what);
    return;
  }
  const eval::DepthMetrics m = acc.MeanOverImages();
  std::printf("  %-34s %4zu images  Abs %6.2f cm  abs-rel %.3f  a1 %5.1f %%  d1 %5.1f %%\n", what, acc.num_images(),
              m.abs_cm(), m.abs_rel, 100 * m.a1, 100 * m.d1);
}

bool ParseLong(const std::string& s, long lo, long hi, long* out) {
  try {
    size_t used = 0;
    const long v = std::stol(s, &used);
    if (used != s.size() || v < lo || v > hi) return false;
    *out = v;
    return true;
  } catch (const std::exception&) {
    return false;
  }
}

bool ParseDouble(const std::string& s, double lo, double hi, double* out) {
  try {
    size_t used = 0;
    const double v = std::stod(s, &used);
    if (used != s.size() || !(v >= lo && v <= hi)) return false;
    *out = v;
    return true;
  } catch (const std::exception&) {
    return false;
  }
}

}  // namespace

int main(int argc, char** argv) {
  tandem::InstallCrashReport("tandem_bench_server");
  std::setvbuf(stdout, nullptr, _IOLBF, 0);  // line by line into logs and tee
  Options o;
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    if (a == "--help" || a == "-h") {
      Usage();
      return 0;
    }
    if (i + 1 >= argc) {
      if (a.rfind("--", 0) == 0) return Fail(a + " needs a value (see --help)", 2);
      return Fail("unknown argument " + a + " (see --help)", 2);
    }
    const std::string v = argv[++i];
    auto bad = [&](const std::string& want) { return Fail("bad value for " + a + ": '" + v + "' (" + want + ")", 2); };
    long n = 0;
    if (a == "--dataset") {
      o.dataset = v;
    } else if (a == "--seed") {
      if (!ParseLong(v, 0, 1L << 62, &n)) return bad("a seed >= 0");
      o.seed = uint64_t(n);
      o.seed_given = true;
    } else if (a == "--frames") {
      if (!ParseLong(v, 1, 100000, &o.frames)) return bad("frames in [1, 100000]");
    } else if (a == "--sessions") {
      auto counts = bench::ParseSessionCounts(v);
      if (!counts.ok()) return Fail("--sessions: " + counts.status().message(), 2);
      o.sessions = *counts;
    } else if (a == "--fps") {
      if (!ParseDouble(v, 0, 1000, &o.fps)) return bad("frames per second in [0, 1000]");
    } else if (a == "--keyframe-every") {
      if (!ParseLong(v, 1, 1000, &n)) return bad("an integer in [1, 1000]");
      o.keyframe_every = int(n);
    } else if (a == "--window") {
      if (!ParseLong(v, 2, 32, &n)) return bad("keyframes in [2, 32]");
      o.window = int(n);
    } else if (a == "--workers") {
      if (!ParseLong(v, 1, 256, &n)) return bad("workers in [1, 256]");
      o.workers = int(n);
    } else if (a == "--server-config") {
      o.server_config = v;
    } else if (a == "--depth-source") {
      o.depth_source = v;
    } else if (a == "--map-device") {
      if (v != "auto" && v != "cpu" && v != "cuda") return bad("auto, cpu or cuda");
      o.map_device = v;
    } else if (a == "--mvs-device") {
      if (v != "auto" && v != "cpu" && v != "cuda" && v.rfind("cuda:", 0) != 0) return bad("auto, cpu, cuda or cuda:N");
      o.mvs_device = v;
    } else if (a == "--max-p95-ms") {
      if (!ParseDouble(v, 0, 1e9, &o.criteria.max_p95_ms)) return bad("milliseconds >= 0");
    } else if (a == "--max-skip") {
      if (!ParseDouble(v, 0, 1, &o.criteria.max_skip)) return bad("a share in [0, 1]");
    } else if (a == "--eval-samples") {
      if (!ParseLong(v, 0, 50000000, &o.eval_samples)) return bad("samples in [0, 50000000]");
    } else if (a == "--store") {
      o.store = v;
    } else {
      return Fail("unknown argument " + a + " (see --help)", 2);
    }
  }
  if (!o.dataset.empty() && o.seed_given) return Fail("--dataset and --seed exclude each other", 2);
  o.criteria.min_tracked_share = 0;  // no VO: every fed frame counts as tracked

  // ---- server configuration ----
  service::ServerOptions so;
  so.log_events = false;
  so.max_sessions = 64;
  {
    auto cfg = ConfigReader::FromFile(o.server_config);
    Status s = cfg.ok() ? apps::ReadMapConfig(*cfg, &so.map) : cfg.status();
    if (s.ok()) s = apps::ReadSchedulerConfig(*cfg, &so.scheduler);
    if (!s.ok()) return Fail(s.ToString(), 2);
  }
  if (!o.depth_source.empty()) {
    auto kind = service::ParseDepthSourceKind(o.depth_source);
    if (!kind.ok()) return Fail("--depth-source: " + kind.status().message(), 2);
    so.map.depth_source = *kind;
  }
  if (!o.map_device.empty()) so.map.device = *service::ParseMapDevice(o.map_device);
  if (!o.mvs_device.empty()) so.map.mvs.device = o.mvs_device;
  if (o.workers > 0) so.scheduler.num_workers = o.workers;
  const bool send_depth = so.map.depth_source == service::DepthSourceKind::kSensor;
  std::mutex fused_mutex;
  std::map<std::string, std::vector<FusedDepth>> fused;  // by session id
  so.map.depth_observer = [&](const std::string& session, uint64_t id, const DepthMap& d,
                              const PinholeCamera& camera, const SE3&) {
    std::lock_guard<std::mutex> lock(fused_mutex);
    fused[session].push_back({id, d, camera});
  };

  const bool own_store = o.store.empty();
  if (own_store) o.store = (fs::temp_directory_path() / (std::string(kName) + "_" + std::to_string(getpid()))).string();
  std::error_code ec;
  fs::create_directories(o.store, ec);
  if (ec) return Fail("cannot create " + o.store + ": " + ec.message());
  // Removes a temporary store (and the sequence rendered into it) on every exit.
  struct RemoveOnExit {
    std::string dir;
    ~RemoveOnExit() {
      if (!dir.empty()) (void)RemoveTree(dir);
    }
  } remove_store{own_store ? o.store : std::string()};

  // ---- the sequence ----
  if (o.dataset.empty()) {
    render::SequenceOptions ro;
    ro.trajectory.num_frames = int(o.frames > 0 ? o.frames : 120);
    o.dataset = (fs::path(o.store) / "sequence").string();
    std::fprintf(stderr, "[%s] rendering seed %llu, %d frames into %s\n", kName, (unsigned long long)o.seed,
                 ro.trajectory.num_frames, o.dataset.c_str());
    if (Status s = render::WriteSequence(o.dataset, ro, o.seed); !s.ok()) return Fail(s.ToString());
  }
  auto opened = OpenDataset(o.dataset);
  if (!opened.ok()) return Fail(opened.status().ToString(), 2);
  std::shared_ptr<const Dataset> dataset(std::move(*opened));
  const PinholeCamera& K = dataset->camera();
  const size_t frames = o.frames > 0 ? std::min(size_t(o.frames), dataset->size()) : dataset->size();
  std::vector<KeyframeData> keyframes;
  std::vector<eval::DepthView> views;  // keyframes' ground truth (observed surface for completion)
  for (size_t i = 0; i < frames; i += size_t(o.keyframe_every)) {
    auto f = dataset->Load(i);
    if (!f.ok()) return Fail(f.status().ToString());
    if (!f->has_pose || f->depth.empty()) {
      return Fail(o.dataset + " frame " + std::to_string(i) + " has no ground-truth pose or depth (need a "
                  "synthetic sequence from tandem_render_sequence)", 2);
    }
    KeyframeData k;
    k.id = keyframes.size() + 1;
    k.frame = i;
    k.timestamp = f->timestamp;
    k.T_world_cam = f->T_world_cam;
    double sum = 0;
    size_t valid = 0;
    for (float d : f->depth.pixels()) {
      if (IsValidDepth(d)) sum += d, ++valid;
    }
    k.mean_depth = valid ? sum / double(valid) : 0;
    k.rgb = std::make_shared<const ImageRgb>(std::move(f->rgb));
    k.depth = std::make_shared<const DepthMap>(std::move(f->depth));
    views.push_back({K, k.T_world_cam, *k.depth});
    keyframes.push_back(std::move(k));
  }
  if (keyframes.size() < 2) return Fail("fewer than 2 keyframes: use more --frames or a smaller --keyframe-every", 2);

  // Ground-truth mesh samples and their observed mask, once.
  eval::MeshEvalOptions me;
  me.sampling.target_count = size_t(o.eval_samples);
  std::vector<Eigen::Vector3f> gt_samples;
  std::vector<uint8_t> gt_observed;
  const std::string gt_mesh_path = (fs::path(o.dataset) / "mesh.ply").string();
  if (o.eval_samples > 0) {
    auto gt_mesh = ReadPly(gt_mesh_path);
    auto samples = gt_mesh.ok() ? eval::SampleMeshSurface(*gt_mesh, me.sampling)
                                : StatusOr<std::vector<Eigen::Vector3f>>(gt_mesh.status());
    if (!samples.ok()) {
      std::fprintf(stderr, "[%s] no mesh metrics: %s\n", kName, samples.status().ToString().c_str());
    } else {
      gt_samples = std::move(*samples);
      gt_observed = eval::ObservedMask(gt_samples, views);
    }
  }

  std::printf("%s: %s, %zu frames at %s, keyframe every %d frames (%zu keyframes), window %d, ground-truth poses, "
              "%u hardware threads\n",
              kName, o.dataset.c_str(), frames, o.fps > 0 ? (std::to_string(o.fps) + " frames/s").c_str() : "full speed",
              o.keyframe_every, keyframes.size(), o.window, std::thread::hardware_concurrency());

  std::vector<bench::LoadRow> rows;
  std::vector<AccuracyRow> accuracy;
  for (int n : o.sessions) {
    service::ServerOptions so_n = so;
    so_n.store_dir = o.store + "/n" + std::to_string(n);
    service::MappingServer server(so_n);
    if (Status s = server.Start("127.0.0.1:0"); !s.ok()) return Fail(s.ToString());
    if (rows.empty()) std::printf("server: %s, %d scheduler workers\n", server.pipeline_description().c_str(),
                                  so.scheduler.num_workers);
    const std::string address = "127.0.0.1:" + std::to_string(server.port());
    std::fprintf(stderr, "[%s] %d session%s on %s\n", kName, n, n > 1 ? "s" : "", address.c_str());
    FeedOptions fo;
    fo.address = address;
    fo.camera = K;
    fo.frames = frames;
    fo.fps = o.fps;
    fo.keyframe_every = o.keyframe_every;
    fo.window = o.window;
    fo.send_depth = send_depth;
    std::vector<std::unique_ptr<SessionRun>> runs;
    std::vector<std::thread> threads;
    const auto t0 = Clock::now();
    for (int k = 0; k < n; ++k) {
      runs.push_back(std::make_unique<SessionRun>());
      threads.emplace_back(RunClient, std::cref(fo), std::cref(keyframes), k, runs.back().get());
    }
    // Progress every 10 s until every client is done.
    for (auto next = t0 + std::chrono::seconds(10);;) {
      bool all = true;
      for (const auto& r : runs) all = all && r->done;
      if (all) break;
      std::this_thread::sleep_for(std::chrono::milliseconds(100));
      if (Clock::now() < next) continue;
      next += std::chrono::seconds(10);
      size_t fed = 0, done = 0;
      for (const auto& r : runs) fed += r->progress_frames, done += r->done ? 1 : 0;
      std::fprintf(stderr, "[%s] %d sessions, %.0f s: %zu / %zu frames fed, %zu sessions finished\n", kName, n,
                   std::chrono::duration<double>(Clock::now() - t0).count(), fed, frames * size_t(n), done);
    }
    for (auto& t : threads) t.join();
    const double wall = std::chrono::duration<double>(Clock::now() - t0).count();

    // ---- what each session measured ----
    std::vector<bench::SessionMeasurement> measured;
    std::vector<std::string> errors;
    service::StageTotals totals;
    std::vector<TriangleMesh> meshes;
    for (const auto& r : runs) {
      if (!r->status.ok()) {
        errors.push_back(r->status.ToString());
        continue;
      }
      bench::SessionMeasurement m;
      if (auto t = server.SessionStageTotals(r->credentials.session_id); t.ok()) m.stages = *t;
      bench::AddStageTotals(&totals, m.stages);
      m.latency_ms = r->latency_ms;
      m.fused = r->client.fused;
      m.skipped = r->client.skipped;
      m.bytes_up = r->client.bytes_up;
      m.bytes_down = r->client.bytes_down;
      m.frames_fed = m.frames_tracked = r->frames_fed;
      m.feed_wall_s = r->feed_wall_s;
      m.wall_s = r->wall_s;
      measured.push_back(std::move(m));
      if (!gt_samples.empty()) {
        auto mesh = FetchMesh(address, r->credentials, o.store + "/mesh.ply");
        if (mesh.ok()) meshes.push_back(std::move(*mesh));
        else std::fprintf(stderr, "[%s] mesh: %s\n", kName, mesh.status().ToString().c_str());
      }
    }
    std::fprintf(stderr, "[%s] %d sessions done in %.1f s; saving and stopping the server\n", kName, n, wall);
    server.Shutdown();

    // ---- accuracy against the renderer's ground truth ----
    std::fprintf(stderr, "[%s] evaluating depth and %zu meshes\n", kName, meshes.size());
    eval::DepthMetricsAccumulator fused_acc, cast_acc;
    auto gt_of = [&](uint64_t id) -> const KeyframeData* {
      return id >= 1 && id <= keyframes.size() ? &keyframes[id - 1] : nullptr;
    };
    {
      std::lock_guard<std::mutex> lock(fused_mutex);
      for (const auto& r : runs) {
        for (const FusedDepth& f : fused[r->credentials.session_id]) {
          const KeyframeData* k = gt_of(f.keyframe_id);
          if (!k) continue;
          auto m = eval::ComputeDepthMetrics(bench::ResampleToCamera(*k->depth, K, f.camera), f.depth);
          if (m.ok()) fused_acc.Add(*m);
        }
        for (const RenderedSample& s : r->rendered) {
          const KeyframeData* k = gt_of(s.keyframe_id);
          if (!k) continue;
          auto m = eval::ComputeDepthMetrics(*k->depth, s.depth);
          if (m.ok()) cast_acc.Add(*m);
        }
      }
      fused.clear();
    }
    AccuracyRow acc;
    acc.sessions = n;
    acc.fused_images = fused_acc.num_images();
    acc.cast_images = cast_acc.num_images();
    if (acc.fused_images) acc.fused = fused_acc.MeanOverImages();
    if (acc.cast_images) acc.cast = cast_acc.MeanOverImages();
    double sum_acc = 0, sum_comp = 0, sum_ratio = 0;
    for (const TriangleMesh& mesh : meshes) {
      if (mesh.triangles.empty()) continue;
      auto pred = eval::SampleMeshSurface(mesh, me.sampling);
      if (!pred.ok()) continue;
      auto m = eval::ComputeMeshMetrics(gt_samples, *pred, me, gt_observed);
      if (!m.ok()) continue;
      sum_acc += m->accuracy_m;
      sum_comp += m->completion_m;
      sum_ratio += m->completion_ratio;
      acc.triangles += double(mesh.triangles.size());
      ++acc.meshes;
    }
    if (acc.meshes) {
      acc.mesh_accuracy_m = sum_acc / double(acc.meshes);
      acc.mesh_completion_m = sum_comp / double(acc.meshes);
      acc.mesh_ratio = sum_ratio / double(acc.meshes);
      acc.triangles /= double(acc.meshes);
    }
    accuracy.push_back(acc);

    const bench::LoadRow row = bench::SummarizeSessions(n, measured, errors, o.criteria);
    std::printf("\n-- %d session%s at once (%.1f s) --\n", n, n > 1 ? "s" : "", wall);
    bench::PrintStageRows(bench::ServerStageRows(totals));
    // The load row now, so a run cut short still says it.
    std::printf("  latency p50 %.0f ms  p95 %.0f ms (%zu depths); windows skipped %llu of %llu; per session up "
                "%.0f B/s, down %.0f B/s; Draco %.2f B/triangle; real time %s%s%s\n",
                row.p50, row.p95, row.depths, (unsigned long long)row.skipped,
                (unsigned long long)(row.fused + row.skipped), row.up, row.down, row.draco_bpt,
                row.real_time ? "yes" : "no", row.error.empty() ? "" : "; error: ", row.error.c_str());
    std::printf("depth vs the renderer's ground truth (metres, no scaling):\n");
    PrintDepthLine(send_depth ? "sensor depth as fused" : "MVS depth as fused (conf. masked)", fused_acc);
    PrintDepthLine("ray-cast depth sent to the client", cast_acc);
    if (acc.meshes) {
      std::printf("  final mesh vs ground truth (mean of %zu sessions, %.0f triangles): accuracy %.2f cm  "
                  "completion %.2f cm  completion ratio (< %.0f cm) %.1f %%\n",
                  acc.meshes, acc.triangles, 100 * acc.mesh_accuracy_m, 100 * acc.mesh_completion_m,
                  100 * me.threshold_m, 100 * acc.mesh_ratio);
    } else {
      std::printf("  final mesh: no evaluation\n");
    }
    rows.push_back(row);
  }

  bench::PrintLoadTable(rows, o.criteria, /*with_tracking=*/false);
  std::printf("\n%8s %8s %9s %7s %8s %9s %7s %9s %9s %8s\n", "sessions", "fused", "abs-rel", "d1", "cast", "abs-rel",
              "d1", "mesh acc", "mesh comp", "ratio");
  for (const AccuracyRow& a : accuracy) {
    std::printf("%8d %8zu %9.3f %6.1f%% %8zu %9.3f %6.1f%%", a.sessions, a.fused_images, a.fused.abs_rel,
                100 * a.fused.d1, a.cast_images, a.cast.abs_rel, 100 * a.cast.d1);
    if (a.meshes) {
      std::printf(" %7.2fcm %7.2fcm %7.1f%%\n", 100 * a.mesh_accuracy_m, 100 * a.mesh_completion_m, 100 * a.mesh_ratio);
    } else {
      std::printf(" %9s %9s %8s\n", "-", "-", "-");
    }
  }
  std::printf("(fused: depth maps as fused, all sessions; cast: ray-cast depths sent back; mesh: mean over sessions, "
              "completion over the surface the keyframes saw)\n");
  return 0;
}
