// tandem_bench_service: the mapping service under load. Prints tables.
//
//   tandem_bench_service --dataset DIR [--sessions 1,2,3] [--fps F] [--last N]
//                        [--server-config configs/server/server.yaml] [--vo-config FILE]
//                        [--depth-source cva_mvsnet|sensor] [--max-p95-ms MS] [--max-skip R]
//
// For each session count N, one MappingServer (the tandem_server library)
// listens on 127.0.0.1 (TCP) in this process and N clients (VO +
// net::MappingClient, tandem_client's code) each stream the same dataset
// at --fps frames per second (VO real-time mode: frames it cannot keep up
// with are dropped) at once. Printed per N: the per-stage table (summed over
// sessions, per frame / keyframe / window), then one row per N with frames/s
// fed and tracked, end-to-end frames/s, keyframe -> rendered-depth latency
// p50/p95, the share of windows skipped by latest-wins, bytes/s up and down
// per session, Draco bytes per triangle, and whether N sessions kept real
// time: p95 latency <= --max-p95-ms, skip share <= --max-skip and >= 90 %
// of the fed frames tracked. Sensor depth needs a client that sends it, so
// the bench uses cva_mvsnet unless told otherwise (then no map is built).
#include <algorithm>
#include <chrono>
#include <cstdio>
#include <filesystem>
#include <string>
#include <thread>
#include <vector>

#include <unistd.h>

#include "bench_report.h"
#include "map_config.h"
#include "pipeline_session.h"
#include "tandem/common/config.h"
#include "tandem/common/io.h"
#include "tandem/service/mapping_server.h"

using namespace tandem;
namespace fs = std::filesystem;

namespace {

void Usage() {
  std::fprintf(stderr,
               "usage: tandem_bench_service --dataset DIR [--sessions 1,2,3] [--fps F] [--first N] [--last N]\n"
               "                            [--server-config FILE] [--vo-config FILE] [--depth-source S]\n"
               "                            [--max-p95-ms MS] [--max-skip R] [--store DIR]\n"
               "  --sessions    session counts to run, one after the other (default 1,2,3)\n"
               "  --fps         frames per second each client feeds (default 10; 0 = as fast as possible)\n"
               "  --max-p95-ms  real-time bound on the keyframe -> rendered depth p95 (default 3000)\n"
               "  --max-skip    real-time bound on the share of windows skipped (default 0.5)\n");
}

void AddVo(vo::VoStats* a, const vo::VoStats& b) {
  a->frames_in += b.frames_in;
  a->frames_tracked += b.frames_tracked;
  a->keyframes += b.keyframes;
  a->tracking_ms_total += b.tracking_ms_total;
  a->frame_ms_total += b.frame_ms_total;
  a->ba_ms_total += b.ba_ms_total;
}

}  // namespace

int main(int argc, char** argv) {
  std::string dataset_dir, server_config = "configs/server/server.yaml", vo_config, depth_source, store;
  std::vector<int> counts = {1, 2, 3};
  double fps = 10;
  bench::RealTimeCriteria criteria;
  size_t first = 0, last = SIZE_MAX;
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    auto next = [&]() -> std::string {
      if (i + 1 >= argc) {
        std::fprintf(stderr, "tandem_bench_service: %s needs a value\n", a.c_str());
        std::exit(2);
      }
      return argv[++i];
    };
    try {
      if (a == "--dataset") dataset_dir = next();
      else if (a == "--server-config") server_config = next();
      else if (a == "--vo-config") vo_config = next();
      else if (a == "--depth-source") depth_source = next();
      else if (a == "--store") store = next();
      else if (a == "--sessions") {
        auto parsed = bench::ParseSessionCounts(next());
        if (!parsed.ok()) {
          std::fprintf(stderr, "tandem_bench_service: --sessions: %s\n", parsed.status().message().c_str());
          return 2;
        }
        counts = *parsed;
      }
      else if (a == "--fps") fps = std::stod(next());
      else if (a == "--max-p95-ms") criteria.max_p95_ms = std::stod(next());
      else if (a == "--max-skip") criteria.max_skip = std::stod(next());
      else if (a == "--first") first = std::stoul(next());
      else if (a == "--last") last = std::stoul(next());
      else if (a == "--help" || a == "-h") {
        Usage();
        return 0;
      } else {
        std::fprintf(stderr, "tandem_bench_service: unknown argument %s\n", a.c_str());
        Usage();
        return 2;
      }
    } catch (const std::exception&) {
      std::fprintf(stderr, "tandem_bench_service: bad value for %s\n", a.c_str());
      return 2;
    }
  }
  if (dataset_dir.empty() || !(fps >= 0)) {
    Usage();
    return 2;
  }
  service::ServerOptions so;
  so.log_events = false;
  {
    auto cfg = ConfigReader::FromFile(server_config);
    Status s = cfg.ok() ? apps::ReadMapConfig(*cfg, &so.map) : cfg.status();
    if (s.ok()) s = apps::ReadSchedulerConfig(*cfg, &so.scheduler);
    if (!s.ok()) {
      std::fprintf(stderr, "tandem_bench_service: %s\n", s.ToString().c_str());
      return 2;
    }
  }
  if (!depth_source.empty()) {
    auto kind = service::ParseDepthSourceKind(depth_source);
    if (!kind.ok()) {
      std::fprintf(stderr, "tandem_bench_service: --depth-source: %s\n", kind.status().message().c_str());
      return 2;
    }
    so.map.depth_source = *kind;
  }
  so.max_sessions = 64;
  auto vo_cfg = vo::app::LoadRunConfig(vo_config);
  if (!vo_cfg.ok()) {
    std::fprintf(stderr, "tandem_bench_service: %s\n", vo_cfg.status().ToString().c_str());
    return 2;
  }
  vo_cfg->vo.verbose = false;
  auto ds = OpenDataset(dataset_dir);
  if (!ds.ok()) {
    std::fprintf(stderr, "tandem_bench_service: %s\n", ds.status().ToString().c_str());
    return 2;
  }
  std::shared_ptr<const Dataset> dataset(std::move(*ds));
  if (store.empty()) store = (fs::temp_directory_path() / ("tandem_bench_service_" + std::to_string(getpid()))).string();
  const size_t end = std::min(last, dataset->size());
  std::printf("tandem_bench_service: %s, frames [%zu, %zu) at %s per session, %u hardware threads\n",
              dataset_dir.c_str(), first, end, fps > 0 ? (std::to_string(fps) + " frames/s").c_str() : "full speed",
              std::thread::hardware_concurrency());

  std::vector<bench::LoadRow> rows;
  for (int n : counts) {
    service::ServerOptions o = so;
    o.store_dir = store + "/n" + std::to_string(n);
    service::MappingServer server(o);
    Status started = server.Start("127.0.0.1:0");
    if (!started.ok()) {
      std::fprintf(stderr, "tandem_bench_service: %s\n", started.ToString().c_str());
      return 1;
    }
    if (rows.empty()) std::printf("server: %s\n", server.pipeline_description().c_str());
    const std::string address = "127.0.0.1:" + std::to_string(server.port());
    std::vector<StatusOr<apps::PipelineSessionResult>> results(size_t(n), Internal("not run"));
    std::vector<std::thread> threads;
    const auto t0 = std::chrono::steady_clock::now();
    for (int k = 0; k < n; ++k) {
      threads.emplace_back([&, k] {
        apps::PipelineSessionOptions po;
        po.address = address;
        po.client_name = "bench " + std::to_string(k);
        po.vo = *vo_cfg;
        po.first = first;
        po.last = end;
        po.feed_fps = fps;
        results[size_t(k)] = apps::RunPipelineSession(*dataset, po);
      });
    }
    for (auto& t : threads) t.join();
    const double wall = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    std::vector<bench::SessionMeasurement> measured;
    std::vector<std::string> errors;
    service::StageTotals totals;
    vo::VoStats vo_totals;
    for (auto& r : results) {
      if (!r.ok()) {
        errors.push_back(r.status().ToString());
        continue;
      }
      bench::SessionMeasurement m;
      auto t = server.SessionStageTotals(r->session_id);
      if (t.ok()) m.stages = *t;
      bench::AddStageTotals(&totals, m.stages);
      AddVo(&vo_totals, r->vo);
      m.latency_ms = r->latency_ms;
      m.fused = r->client.fused;
      m.skipped = r->client.skipped;
      m.bytes_up = r->client.bytes_up;
      m.bytes_down = r->client.bytes_down;
      m.frames_fed = r->frames_fed;
      m.frames_tracked = r->vo.frames_tracked;
      m.feed_wall_s = r->vo_wall_s;
      m.wall_s = r->wall_s;
      measured.push_back(std::move(m));
    }
    server.Shutdown();
    std::printf("\n-- %d session%s at once (%.1f s) --\n", n, n > 1 ? "s" : "", wall);
    apps::PrintStageTable(totals, vo_totals);
    rows.push_back(bench::SummarizeSessions(n, measured, errors, criteria));
  }
  bench::PrintLoadTable(rows, criteria, /*with_tracking=*/true);
  (void)RemoveTree(store);
  return 0;
}
