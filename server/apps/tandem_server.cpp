// tandem_server: the TANDEM mapping server.
//
//   tandem_server --listen 127.0.0.1:50051 --store DIR [--config configs/server/server.yaml]
//                 [--depth-source sensor|cva_mvsnet]
//
// Serves tandem.v1.Mapping (plus gRPC health and reflection) until SIGTERM or
// SIGINT, then saves every open session to DIR and exits 0. With tls.cert_file
// and tls.key_file in the config the port is TLS (else insecure, logged). With dds.enabled
// in the config, every session's mesh blocks are also published on a DDS
// topic (server/dds).
#include <csignal>
#include <cstdio>
#include <cstring>
#include <memory>
#include <string>

#include "map_config.h"
#include "tandem/common/config.h"
#include "tandem/common/crash_report.h"
#include "tandem/service/mapping_server.h"
#ifdef TANDEM_HAVE_DDS
#include "tandem/dds/mesh_dds.h"
#endif

using namespace tandem;

namespace {

void Usage() {
  std::fprintf(stderr,
               "usage: tandem_server --listen HOST:PORT --store DIR [--config FILE.yaml] [--depth-source S]\n"
               "  --listen        address to serve on (port 0 picks a free port, printed on start)\n"
               "  --store         directory of saved sessions (created if missing)\n"
               "  --config        YAML preset (see configs/server/server.yaml)\n"
               "  --depth-source  sensor | cva_mvsnet: overrides the config's depth_source (what sessions fuse)\n");
}

// The dds: section of the config.
struct DdsConfig {
  bool enabled = false;
  int domain_id = 0;
  std::string topic = "tandem/mesh_blocks";
  std::string network_interface;
};

Status ReadConfig(const std::string& path, service::ServerOptions* o, DdsConfig* dds) {
  TANDEM_ASSIGN_OR_RETURN(ConfigReader cfg, ConfigReader::FromFile(path));
  ConfigReader d = cfg.Section("dds");
  TANDEM_RETURN_IF_ERROR(d.Get("enabled", &dds->enabled));
  TANDEM_RETURN_IF_ERROR(d.Get("domain_id", &dds->domain_id, 0, 230));
  TANDEM_RETURN_IF_ERROR(d.Get("topic", &dds->topic));
  TANDEM_RETURN_IF_ERROR(d.Get("network_interface", &dds->network_interface));
  TANDEM_RETURN_IF_ERROR(cfg.Get("max_sessions", &o->max_sessions, 1, 100000));
  TANDEM_RETURN_IF_ERROR(cfg.Get("idle_timeout_s", &o->idle_timeout_s, 0.01, 1e9));
  TANDEM_RETURN_IF_ERROR(cfg.Get("max_receive_message_bytes", &o->max_receive_message_bytes, 1024, 1 << 30));
  int batch = int(o->mesh_batch_bytes);
  TANDEM_RETURN_IF_ERROR(cfg.Get("mesh_batch_bytes", &batch, 1024, 64 << 20));
  o->mesh_batch_bytes = size_t(batch);
  TANDEM_RETURN_IF_ERROR(cfg.Get("max_keyframes_in_flight", &o->max_keyframes_in_flight, 1, 1024));
  TANDEM_RETURN_IF_ERROR(cfg.Get("log_events", &o->log_events));
  // gpus: all | [indices]
  if (cfg.Has("gpus")) {
    std::vector<double> gpus;
    std::string all;
    if (cfg.Get("gpus", &gpus).ok()) {
      o->gpus.clear();
      for (double g : gpus) {
        if (g < 0 || g > 1024 || g != double(int(g))) {
          char text[32];
          std::snprintf(text, sizeof text, "%g", g);
          return InvalidArgument(cfg.Where("gpus") + ": " + text + " is not a CUDA device index");
        }
        o->gpus.push_back(int(g));
      }
      if (o->gpus.empty()) return InvalidArgument(cfg.Where("gpus") + " is empty: use all, or list device indices");
    } else if (!cfg.Get("gpus", &all).ok() || all != "all") {
      return InvalidArgument(cfg.Where("gpus") + " must be all or a list of CUDA device indices, e.g. [0, 1]");
    } else {
      o->gpus.clear();
    }
  }
  TANDEM_RETURN_IF_ERROR(cfg.Get("gpu_memory_limit_mib", &o->gpu_memory_limit_mib, 0, 1 << 30));

  ConfigReader tls = cfg.Section("tls");
  TANDEM_RETURN_IF_ERROR(tls.Get("cert_file", &o->tls.cert_file));
  TANDEM_RETURN_IF_ERROR(tls.Get("key_file", &o->tls.key_file));
  TANDEM_RETURN_IF_ERROR(tls.Get("client_ca_file", &o->tls.client_ca_file));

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

  // depth_source, map: and mvs: (shared with the one-process commands).
  TANDEM_RETURN_IF_ERROR(apps::ReadMapConfig(cfg, &o->map));
  return cfg.Finish();
}

}  // namespace

int main(int argc, char** argv) {
  tandem::InstallCrashReport("tandem_server");
  std::string listen, store, config, depth_source;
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
    else if (a == "--depth-source") value(&depth_source);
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
  DdsConfig dds;
  if (!config.empty()) {
    Status s = ReadConfig(config, &options, &dds);
    if (!s.ok()) {
      std::fprintf(stderr, "tandem_server: %s\n", s.ToString().c_str());
      return 2;
    }
  }
  if (!depth_source.empty()) {
    auto kind = service::ParseDepthSourceKind(depth_source);
    if (!kind.ok()) {
      std::fprintf(stderr, "tandem_server: --depth-source: %s\n", kind.status().message().c_str());
      return 2;
    }
    options.map.depth_source = *kind;
  }
#ifdef TANDEM_HAVE_DDS
  std::shared_ptr<dds::MeshPublisher> publisher;
  if (dds.enabled) {
    dds::DdsOptions d;
    d.domain_id = dds.domain_id;
    d.topic = dds.topic;
    d.network_interface = dds.network_interface;
    auto created = dds::MeshPublisher::Create(d);
    if (!created.ok()) {
      std::fprintf(stderr, "tandem_server: dds: %s\n", created.status().ToString().c_str());
      return 2;
    }
    publisher = std::move(*created);
    options.mesh_observer.on_blocks = [publisher](const std::string& id, double step, uint64_t generation,
                                                  const std::vector<service::EncodedBlock>& blocks) {
      std::vector<dds::MeshPublisher::Block> out(blocks.size());
      for (size_t i = 0; i < blocks.size(); ++i) {
        out[i] = {blocks[i].index.x, blocks[i].index.y, blocks[i].index.z, blocks[i].version, blocks[i].draco};
      }
      Status st = publisher->Publish(id, step, generation, out);
      if (!st.ok()) std::fprintf(stderr, "tandem_server: dds: session %s: %s\n", id.c_str(), st.ToString().c_str());
    };
    options.mesh_observer.on_closed = [publisher](const std::string& id) { (void)publisher->ForgetSession(id); };
    std::fprintf(stderr, "tandem_server: publishing mesh blocks on DDS domain %d, topic \"%s\"%s%s\n", d.domain_id,
                 d.topic.c_str(), d.network_interface.empty() ? "" : ", interface ", d.network_interface.c_str());
  }
#else
  if (dds.enabled) {
    std::fprintf(stderr, "tandem_server: dds.enabled, but this build has no DDS (install cyclonedds-dev)\n");
    return 2;
  }
#endif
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
