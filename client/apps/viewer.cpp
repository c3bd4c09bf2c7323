// tandem_viewer: follows a session's mesh (gRPC SubscribeMesh, or the DDS
// topic of server/dds), keeps the assembled mesh and writes it as PLY/OBJ
// on exit (SIGINT/SIGTERM) or every N seconds. Prints what it receives.
#include <atomic>
#include <chrono>
#include <csignal>
#include <cstdio>
#include <filesystem>
#include <mutex>
#include <string>
#include <thread>

#include "tandem/common/mesh.h"
#include "tandem/net/mapping_client.h"
#include "tandem/net/mesh_follower.h"
#ifdef TANDEM_HAVE_DDS
#include "tandem/dds/mesh_dds.h"
#endif

using namespace tandem;

namespace {

void Usage() {
  std::fprintf(stderr,
               "usage: tandem_viewer (--server HOST:PORT --session ID --token T | --dds [--domain N] [--topic NAME]\n"
               "                      [--interface ADDR] --session ID) [--out mesh.ply] [--every N] [--obj]\n"
               "                      [--quiet] [--exit-at-blocks N] [--timeout S]\n"
               "                      [--tls-ca FILE [--tls-cert FILE --tls-key FILE] [--tls-server-name NAME]]\n"
               "  --server/--token  gRPC: SubscribeMesh with the session's viewer token\n"
               "  --tls-ca          gRPC over TLS: the CA that signed the server's certificate (else insecure)\n"
               "  --tls-cert/--tls-key  client certificate + key, for a server that requires them (tls.client_ca_file)\n"
               "  --tls-server-name the name in the server's certificate, when it is not the --server host\n"
               "  --dds             DDS: the server's mesh topic (server.yaml dds.enabled); --interface 127.0.0.1\n"
               "                    keeps DDS on this host (else CYCLONEDDS_URI / Cyclone defaults)\n"
               "  --out             mesh file written on exit and every --every seconds (default mesh.ply)\n"
               "  --obj             write Wavefront OBJ instead of PLY\n"
               "  --exit-at-blocks  exit (after writing) once this many blocks are held (tests)\n"
               "  --timeout         give up after S seconds (exit 1 when --exit-at-blocks was not reached)\n");
}

std::atomic<bool> g_stop{false};
void OnSignal(int) { g_stop = true; }

Status WriteMesh(const net::MeshAssembler& assembler, double step, const std::string& path, bool obj,
                 size_t* triangles) {
  if (!(step > 0)) return FailedPrecondition("no lattice step known yet (nothing received)");
  size_t bad = 0;
  TANDEM_ASSIGN_OR_RETURN(TriangleMesh mesh, assembler.BuildMesh(step, &bad));
  if (bad) std::fprintf(stderr, "tandem_viewer: %zu blocks failed to decode\n", bad);
  const std::string tmp = path + ".tmp";
  TANDEM_RETURN_IF_ERROR(obj ? WriteObj(tmp, mesh) : WritePly(tmp, mesh));
  std::error_code ec;
  std::filesystem::rename(tmp, path, ec);
  if (ec) return InvalidArgument("cannot write " + path + ": " + ec.message());
  *triangles = mesh.triangles.size();
  return Status::Ok();
}

}  // namespace

int main(int argc, char** argv) {
  std::string server, session, token, topic = "tandem/mesh_blocks", iface, out;
  net::ChannelSecurity security;
  bool use_dds = false, obj = false, quiet = false;
  int domain = 0;
  double every = 0, timeout = 0;
  long exit_at = -1;
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    auto next = [&]() -> std::string {
      if (i + 1 >= argc) {
        std::fprintf(stderr, "tandem_viewer: %s needs a value\n", a.c_str());
        std::exit(2);
      }
      return argv[++i];
    };
    try {
      if (a == "--server") server = next();
      else if (a == "--session") session = next();
      else if (a == "--token") token = next();
      else if (a == "--tls-ca") security.ca_file = next();
      else if (a == "--tls-cert") security.cert_file = next();
      else if (a == "--tls-key") security.key_file = next();
      else if (a == "--tls-server-name") security.server_name = next();
      else if (a == "--dds") use_dds = true;
      else if (a == "--domain") domain = std::stoi(next());
      else if (a == "--topic") topic = next();
      else if (a == "--interface") iface = next();
      else if (a == "--out") out = next();
      else if (a == "--every") every = std::stod(next());
      else if (a == "--obj") obj = true;
      else if (a == "--quiet") quiet = true;
      else if (a == "--exit-at-blocks") exit_at = std::stol(next());
      else if (a == "--timeout") timeout = std::stod(next());
      else if (a == "--help" || a == "-h") {
        Usage();
        return 0;
      } else {
        std::fprintf(stderr, "tandem_viewer: unknown argument %s\n", a.c_str());
        Usage();
        return 2;
      }
    } catch (const std::exception&) {
      std::fprintf(stderr, "tandem_viewer: bad value for %s\n", a.c_str());
      return 2;
    }
  }
  if (use_dds && security.tls()) {
    std::fprintf(stderr, "tandem_viewer: --tls-* apply to gRPC (--server), not to --dds\n");
    return 2;
  }
  if (session.empty() || (use_dds == !server.empty()) || (!use_dds && token.empty())) {
    Usage();
    return 2;
  }
  if (out.empty()) out = obj ? "mesh.obj" : "mesh.ply";
  std::signal(SIGINT, OnSignal);
  std::signal(SIGTERM, OnSignal);

  net::MeshAssembler assembler;
  std::atomic<double> step{0.0};  // DDS: from the samples (gRPC: the follower's, from the stream)
  std::mutex print_mutex;
  std::unique_ptr<net::GrpcMeshFollower> follower;
#ifdef TANDEM_HAVE_DDS
  std::unique_ptr<dds::MeshSubscriber> subscriber;
#endif
  const auto t0 = std::chrono::steady_clock::now();
  auto elapsed = [&] { return std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count(); };
  if (use_dds) {
#ifdef TANDEM_HAVE_DDS
    dds::DdsOptions o;
    o.domain_id = domain;
    o.topic = topic;
    o.network_interface = iface;
    auto sub = dds::MeshSubscriber::Create(o, session, [&](const dds::MeshBlockSample& b) {
      if (b.lattice_step > 0) step = b.lattice_step;
      assembler.Apply(b.x, b.y, b.z, b.version, b.draco);
      if (!quiet) {
        std::lock_guard<std::mutex> lock(print_mutex);
        std::printf("[%6.2fs] dds block (%d,%d,%d) v%llu %s; holding %zu blocks, %s\n", elapsed(), b.x, b.y, b.z,
                    static_cast<unsigned long long>(b.version),
                    b.draco->empty() ? "disposed" : net::HumanBytes(double(b.draco->size())).c_str(),
                    assembler.num_blocks(), net::HumanBytes(double(assembler.total_bytes())).c_str());
      }
    });
    if (!sub.ok()) {
      std::fprintf(stderr, "tandem_viewer: %s\n", sub.status().ToString().c_str());
      return 1;
    }
    subscriber = std::move(*sub);
    std::printf("following session %s on DDS domain %d, topic \"%s\"\n", session.c_str(), domain, topic.c_str());
#else
    std::fprintf(stderr, "tandem_viewer: this build has no DDS (install cyclonedds-dev)\n");
    return 2;
#endif
  } else {
    net::GrpcFollowerOptions o;
    o.server_address = server;
    o.session_id = session;
    o.token = token;
    o.security = security;
    std::printf("connecting to %s: %s\n", server.c_str(), security.Describe().c_str());
    std::fflush(stdout);
    auto f = net::GrpcMeshFollower::Create(o, &assembler);
    if (!f.ok()) {
      std::fprintf(stderr, "tandem_viewer: %s\n", f.status().ToString().c_str());
      return 1;
    }
    follower = std::move(*f);
    follower->SetUpdateCallback([&](const net::MeshUpdateInfo& u) {
      if (quiet) return;
      std::lock_guard<std::mutex> lock(print_mutex);
      std::printf("[%6.2fs] generation %llu%s: %zu blocks (%zu deleted), %s; holding %zu blocks, %s\n", elapsed(),
                  static_cast<unsigned long long>(u.generation),
                  u.snapshot ? (u.last_of_snapshot ? " (snapshot, last)" : " (snapshot)") : "", u.blocks, u.deleted,
                  net::HumanBytes(double(u.bytes)).c_str(), assembler.num_blocks(),
                  net::HumanBytes(double(assembler.total_bytes())).c_str());
    });
    follower->Start();
    std::printf("following session %s on %s\n", session.c_str(), server.c_str());
  }
  std::fflush(stdout);

  int rc = 0;
  auto last_write = std::chrono::steady_clock::now();
  for (;;) {
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
    if (g_stop) break;
    if (exit_at >= 0 && long(assembler.num_blocks()) >= exit_at) {
      const bool snapshot_ok = !follower || follower->snapshot_complete();
      if (snapshot_ok) {
        std::printf("[%6.2fs] holding %zu blocks: done\n", elapsed(), assembler.num_blocks());
        break;
      }
    }
    if (timeout > 0 && elapsed() > timeout) {
      std::fprintf(stderr, "tandem_viewer: timeout after %.1f s holding %zu blocks\n", timeout, assembler.num_blocks());
      if (exit_at >= 0) rc = 1;
      break;
    }
    if (every > 0 && std::chrono::duration<double>(std::chrono::steady_clock::now() - last_write).count() >= every) {
      last_write = std::chrono::steady_clock::now();
      const double started = elapsed();  // the schedule's time: a big mesh takes a while to write
      size_t tris = 0;
      Status w = WriteMesh(assembler, follower ? follower->lattice_step() : step.load(), out, obj, &tris);
      if (w.ok() && !quiet) std::printf("[%6.2fs] wrote %s (%zu triangles)\n", started, out.c_str(), tris);
    }
    std::fflush(stdout);
  }
  if (follower) follower->Stop();
#ifdef TANDEM_HAVE_DDS
  subscriber.reset();
#endif
  size_t tris = 0;
  Status w = WriteMesh(assembler, follower ? follower->lattice_step() : step.load(), out, obj, &tris);
  if (w.ok()) {
    std::printf("wrote %s: %zu blocks, %zu triangles, %s of Draco\n", out.c_str(), assembler.num_blocks(), tris,
                net::HumanBytes(double(assembler.total_bytes())).c_str());
  } else {
    std::fprintf(stderr, "tandem_viewer: %s\n", w.ToString().c_str());
    if (assembler.num_blocks() > 0) rc = 1;
  }
  return rc;
}
