// The TANDEM mapping server: the tandem.v1.Mapping gRPC service (callback
// API), its sessions and the scheduler that runs their map work.
//
// Threads: gRPC's callback threads only validate, look up and queue (they
// never decode, fuse, save or wait); every session's work runs as jobs of its
// scheduler lane on the scheduler's workers; one housekeeping thread expires
// idle sessions. Each stream has one outgoing queue with one write in flight.
//
// A session's close (CloseSession) or expiry ends its open Track stream as
// soon as it is done (after the write in flight), from the scheduler worker
// that retired it, with the code a new Track call on the session then gets:
// saved -> FAILED_PRECONDITION ("... was closed (CloseSession) and saved to
// <dir>: call LoadSession to resume it", or "... expired ..."), discarded ->
// NOT_FOUND. While a session is being closed or loaded, calls naming it get
// FAILED_PRECONDITION (not open; LoadSession answers UNAVAILABLE, retry).
//
// Typical use (the tandem_server command):
//   MappingServer server(options);
//   TANDEM_RETURN_IF_ERROR(server.Start("127.0.0.1:50051"));
//   ... wait for SIGTERM ...
//   server.Shutdown();   // saves every session
#pragma once

#include <functional>
#include <memory>
#include <string>
#include <vector>

#include "tandem/common/status.h"
#include "tandem/service/placement.h"
#include "tandem/service/scheduler.h"
#include "tandem/service/session.h"

namespace grpc {
class Channel;
}

namespace tandem::service {

/// Optional observer of every session's mesh (the DDS publisher of the
/// tandem_server command). Both functions run on scheduler workers and must
/// not block for long.
struct MeshObserver {
  /// Changed blocks of a session (empty draco = deleted), after each map job;
  /// every block once when a session is opened or loaded. `lattice_step` is
  /// the session's Draco lattice step (MeshCodecOptions::step).
  std::function<void(const std::string& session_id, double lattice_step, uint64_t generation,
                     const std::vector<EncodedBlock>& blocks)>
      on_blocks;
  /// The session was closed or expired (its blocks stay as they were).
  std::function<void(const std::string& session_id)> on_closed;
};

/// TLS of the listening port (grpc::SslServerCredentials). Off (an insecure
/// port, logged as such) while cert_file is empty. Files are PEM and are read
/// once by Start().
struct ServerTlsOptions {
  std::string cert_file;       ///< the server's certificate chain
  std::string key_file;        ///< the private key of cert_file
  std::string client_ca_file;  ///< optional: CA(s) that must have signed every client's certificate (mutual TLS)
  bool enabled() const { return !cert_file.empty(); }
  Status Validate() const;
};

struct ServerOptions {
  std::string store_dir;            ///< saved sessions live in store_dir/<session id>/ (required)
  int max_sessions = 16;            ///< open (in-memory) sessions
  double idle_timeout_s = 600;      ///< a session with no stream and no call for this long is saved and closed
  int max_receive_message_bytes = 16 << 20;  ///< larger messages are refused (RESOURCE_EXHAUSTED)
  size_t mesh_batch_bytes = 64 << 10;        ///< Draco bytes per MeshUpdate (about)
  int max_keyframes_in_flight = 4;  ///< per Track stream; reading pauses beyond (flow control)
  /// CUDA devices sessions are placed on (placement.h: the least loaded
  /// one); empty = every visible device. Ignored (logged) when no session
  /// work runs on CUDA (map and MVS on the CPU, or no GPU). An MVS device
  /// named cuda:N (map.mvs.device) pins every session to N.
  std::vector<int> gpus;
  /// Per GPU: the most memory the server accounts there (its MVS engine
  /// plus every session's estimate, placement.h), MiB; 0 = no limit. A
  /// session that fits on no GPU is refused with RESOURCE_EXHAUSTED. Needs
  /// session.max_blocks > 0 (every session then has a block budget).
  int gpu_memory_limit_mib = 0;
  SchedulerOptions scheduler;
  SessionLimits session;
  MapDefaults map;
  ServerTlsOptions tls;        ///< empty: insecure (loopback, trusted networks)
  MeshObserver mesh_observer;  ///< empty functions: no observer
  /// Logs one line per session event to stderr.
  bool log_events = true;
  Status Validate() const;
};

class MappingServer {
 public:
  explicit MappingServer(ServerOptions options);
  ~MappingServer();  ///< Shutdown() if still running
  MappingServer(const MappingServer&) = delete;
  MappingServer& operator=(const MappingServer&) = delete;

  /// Listens on `address` ("host:port"; port 0 picks a free one; "" = no
  /// port, in-process channels only).
  Status Start(const std::string& address);
  /// The port actually bound (after Start).
  int port() const;
  /// Stops accepting calls, ends open streams, lets queued map work finish,
  /// saves every open session and stops the workers. Idempotent.
  void Shutdown();
  /// Blocks until Shutdown() has completed (from another thread).
  void Wait();

  size_t num_open_sessions() const;
  /// What the placement has on each GPU now (empty: sessions run on the CPU).
  std::vector<GpuLoad> gpu_loads() const;
  Scheduler::Stats scheduler_stats() const;
  /// A channel to this server inside the process (no socket; after Start):
  /// the one-process pipeline (tandem_run) connects its client through it.
  std::shared_ptr<grpc::Channel> InProcessChannel() const;
  /// Per-stage time totals of an open session (NotFound otherwise).
  StatusOr<StageTotals> SessionStageTotals(const std::string& session_id) const;
  /// The line PrepareMapDefaults gave at Start (depth source, map device).
  std::string pipeline_description() const;

  class Impl;

 private:
  std::unique_ptr<Impl> impl_;
};

}  // namespace tandem::service
