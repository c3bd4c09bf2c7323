// A viewer's copy of a session's mesh, and following it over gRPC.
//
// MeshAssembler holds the latest Draco bytes of every block (the same shape
// whatever the transport: SubscribeMesh over gRPC, or the DDS topic of
// server/dds) and joins the decoded blocks into one mesh on demand.
//
// GrpcMeshFollower runs SubscribeMesh on its own thread: the snapshot first,
// then deltas; when the stream drops it reconnects with exponential
// back-off and resumes from the generation it holds (since_generation).
#pragma once

#include <cstdint>
#include <functional>
#include <map>
#include <memory>
#include <mutex>
#include <string>
#include <tuple>

#include "tandem/common/mesh.h"
#include "tandem/common/status.h"
#include "tandem/net/channel_security.h"

namespace tandem::net {

/// Thread-safe.
class MeshAssembler {
 public:
  /// Stores a block's bytes (empty or null = the block was deleted). An
  /// older version than the one held is ignored (version 0 always applies).
  void Apply(int x, int y, int z, uint64_t version, std::shared_ptr<const std::string> draco);
  size_t num_blocks() const;
  size_t total_bytes() const;
  /// Every block decoded with `lattice_step` and joined. Blocks that fail
  /// to decode are skipped and counted in *bad (if given).
  StatusOr<TriangleMesh> BuildMesh(double lattice_step, size_t* bad = nullptr) const;

 private:
  struct Block {
    uint64_t version = 0;
    std::shared_ptr<const std::string> draco;
  };
  mutable std::mutex mutex_;
  std::map<std::tuple<int, int, int>, Block> blocks_;
  size_t bytes_ = 0;
};

struct GrpcFollowerOptions {
  std::string server_address;   ///< host:port
  std::string session_id;
  std::string token;            ///< the viewer (or read-write) token
  double initial_backoff_s = 0.2;
  double max_backoff_s = 4.0;
  int max_receive_message_bytes = 256 << 20;
  ChannelSecurity security;     ///< TLS when security.ca_file is set; else insecure
  Status Validate() const;
};

/// What one MeshUpdate brought (for logs).
struct MeshUpdateInfo {
  uint64_t generation = 0;
  bool snapshot = false, last_of_snapshot = false;
  size_t blocks = 0, deleted = 0, bytes = 0;
};

class GrpcMeshFollower {
 public:
  using UpdateCallback = std::function<void(const MeshUpdateInfo&)>;

  /// Calls DescribeSession once (to check access and learn the voxel size).
  static StatusOr<std::unique_ptr<GrpcMeshFollower>> Create(const GrpcFollowerOptions& options,
                                                            MeshAssembler* assembler);
  ~GrpcMeshFollower();  ///< Stop()
  GrpcMeshFollower(const GrpcMeshFollower&) = delete;
  GrpcMeshFollower& operator=(const GrpcMeshFollower&) = delete;

  /// Called on the follower's thread for each MeshUpdate.
  void SetUpdateCallback(UpdateCallback callback);
  void Start();
  void Stop();

  /// The session's Draco lattice step, as the server states it
  /// (SessionInfo.mesh_lattice_step, then every MeshUpdate.lattice_step);
  /// voxel size / 256 only from a server that states none.
  double lattice_step() const;
  uint64_t generation() const;       ///< the generation the assembler holds
  bool snapshot_complete() const;    ///< the first snapshot has arrived in full
  /// Waits for snapshot_complete(); false on timeout.
  bool WaitForSnapshot(double timeout_s) const;
  uint64_t bytes_received() const;
  uint64_t reconnects() const;
  /// The last stream error ("" while none).
  std::string last_error() const;

  struct Impl;

 private:
  explicit GrpcMeshFollower(std::unique_ptr<Impl> impl);
  std::unique_ptr<Impl> impl_;
};

}  // namespace tandem::net
