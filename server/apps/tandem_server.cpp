// tandem_server: the TANDEM mapping server.
//
//   tandem_server --listen 127.0.0.1:50051 --store DIR [--config configs/server/server.yaml]
//
// Serves tandem.v1.Mapping (plus gRPC health and reflection) until SIGTERM or
// SIGINT, then saves every open session to DIR and exits 0.
#include <csignal>
#include <cstdio>
#include <cstring>
#include <string>

#include "tandem/common/config.h"
#include "tandem/service/mapping_server.h"

using namespace tandem;

namespace {

void Usage() {
  std::fprintf(stderr,
               "usage: tandem_server --listen HOST:PORT --store DIR [--config FILE.yaml]\n"
               "  --listen  address to serve on (port 0 picks a free port, printed on start)\n"
               "  --store   directory of saved sessions (created if missing)\n"
               "  --config  YAML preset (see configs/server/server.yaml)\n");
}

Status ReadConfig(const std::string& path, service::ServerOptions* o) {
  TANDEM_ASSIGN_OR_RETURN(ConfigReader cfg, ConfigReader::FromFile(path));
  TANDEM_RETURN_IF_ERROR(cfg.Get("max_sessions", &o->max_sessions, 1, 100000));
  TANDEM_RETURN_IF_ERROR(cfg.Get("idle_timeout_s", &o->idle_timeout_s, 0.01, 1e9));
  TANDEM_RETURN_IF_ERROR(cfg.Get("max_receive_message_bytes", &o->max_receive_message_bytes, 1024, 1 << 30));
  int batch = int(o->mesh_batch_bytes);
  TANDEM_RETURN_IF_ERROR(cfg.Get("mesh_batch_bytes", &batch, 1024, 64 << 20));
  o->mesh_batch_bytes = size_t(batch);
  TANDEM_RETURN_IF_ERROR(cfg.Get("max_keyframes_in_flight", &o->max_keyframes_in_flight, 1, 1024));
  TANDEM_RETURN_IF_ERROR(cfg.Get("log_events", &o->log_events));

  ConfigReader sched = cfg.Section("scheduler");
  TANDEM_RETURN_IF_ERROR(sched.Get("num_workers", &o->scheduler.num_workers, 1, 256));
  int per_lane = int(o->scheduler.max_ordered_per_lane);
  TANDEM_RETURN_IF_ERROR(sched.Get("max_ordered_per_lane", &per_lane, 1, 100000));
  o->scheduler.max_ordered_per_lane = size_t(per_lane);

  ConfigReader sess = cfg.Section("session");
  TANDEM_RETURN_IF_ERROR(sess.Get("max_keyframes", &o->session.max_keyframes, 1, 10000000));
  TANDEM_RETURN_IF_ERROR(sess.Get("max_blocks", &o->session.max_blocks, 0, 100000000));
  TANDEM_RETURN_IF_ERROR(sess.Get("max_bytes_per_s", &o->session.max_bytes_per_s, 0, 1e12));
  TANDEM_RETURN_IF_ERROR(sess.Get("burst_s", &o->session.burst_s, 0.001, 3600));
  TANDEM_RETURN_IF_ERROR(sess.Get("max_window", &o->session.max_window, 1, 1024));

  ConfigReader map = cfg.Section("map");
  tsdf::TsdfOptions& t = o->map.tsdf;
  TANDEM_RETURN_IF_ERROR(map.Get("voxel_size_m", &t.voxel_size_m, 1e-4, 1.0));
  TANDEM_RETURN_IF_ERROR(map.Get("truncation_m", &t.truncation_m, 1e-4, 10.0));
  TANDEM_RETURN_IF_ERROR(map.Get("max_weight", &t.max_weight, 1.0, 1e6));
  TANDEM_RETURN_IF_ERROR(map.Get("min_depth_m", &t.min_depth_m, 0.0, 1e3));
  TANDEM_RETURN_IF_ERROR(map.Get("max_depth_m", &t.max_depth_m, 1e-3, 1e3));
  std::string policy = tsdf::BudgetPolicyName(t.budget_policy);
  TANDEM_RETURN_IF_ERROR(map.GetChoice("budget_policy", &policy, {"evict_farthest", "refuse"}));
  t.budget_policy = policy == "refuse" ? tsdf::BudgetPolicy::kRefuse : tsdf::BudgetPolicy::kEvictFarthest;
  TANDEM_RETURN_IF_ERROR(map.Get("map_threads", &o->map.map_threads, 1, 256));
  TANDEM_RETURN_IF_ERROR(map.Get("mesh_steps_per_voxel", &o->map.mesh_steps_per_voxel, 1, 4096));
  TANDEM_RETURN_IF_ERROR(map.Get("min_confidence", &o->map.min_confidence, 0.0, 1.0));
  return cfg.Finish();
}

}  // namespace

int main(int argc, char** argv) {
  std::string listen, store, config;
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    auto value = [&](std::string* out) {
      if (i + 1 >= argc) {
        std::fprintf(stderr, "tandem_server: %s needs a value\n", a.c_str());
        std::exit(2);
      }
      *out = argv[++i];
    };
    if (a == "--listen") value(&listen);
    else if (a == "--store") value(&store);
    else if (a == "--config") value(&config);
    else if (a == "--help" || a == "-h") {
      Usage();
      return 0;
    } else {
      std::fprintf(stderr, "tandem_server: unknown argument %s\n", a.c_str());
      Usage();
      return 2;
    }
  }
  if (listen.empty() || store.empty()) {
    Usage();
    return 2;
  }
  service::ServerOptions options;
  options.store_dir = store;
  if (!config.empty()) {
    Status s = ReadConfig(config, &options);
    if (!s.ok()) {
      std::fprintf(stderr, "tandem_server: %s\n", s.ToString().c_str());
      return 2;
    }
  }
  // Block the stop signals in every thread; main waits for them below.
  sigset_t stop;
  sigemptyset(&stop);
  sigaddset(&stop, SIGTERM);
  sigaddset(&stop, SIGINT);
  pthread_sigmask(SIG_BLOCK, &stop, nullptr);

  service::MappingServer server(options);
  Status started = server.Start(listen);
  if (!started.ok()) {
    std::fprintf(stderr, "tandem_server: %s\n", started.ToString().c_str());
    return 1;
  }
  std::printf("tandem_server: serving on port %d\n", server.port());
  std::fflush(stdout);
  int sig = 0;
  sigwait(&stop, &sig);
  std::fprintf(stderr, "tandem_server: %s received\n", sig == SIGTERM ? "SIGTERM" : "SIGINT");
  server.Shutdown();
  return 0;
}
