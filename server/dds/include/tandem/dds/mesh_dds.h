// Mesh blocks over DDS (Eclipse Cyclone DDS).
//
// One topic (default "tandem/mesh_blocks") of type tandem_idl::MeshBlock
// (idl/mesh_block.idl), keyed by (session id, block x, y, z) and carrying the
// block's version, the session's mesh generation, the Draco lattice step and
// the Draco bytes. QoS on both sides: RELIABLE, TRANSIENT_LOCAL, KEEP_LAST 1
// per instance, so a reader that joins late gets the latest version of every
// block still alive; a block that became empty is disposed (dds_dispose) and
// disappears from every reader. Deleting the writer (server exit) or
// ForgetSession only unregisters instances: readers keep what they have.
//
// The server side (MeshPublisher) is fed by the tandem_server command from
// ServerOptions::mesh_observer; viewers use MeshSubscriber, which keeps the
// current blocks and calls back for every change.
//
// Network: DdsOptions::network_interface restricts Cyclone to one interface;
// "127.0.0.1" keeps all traffic on this host (unicast discovery between the
// participants of this machine). Empty keeps Cyclone's own configuration
// (the CYCLONEDDS_URI environment variable, else its defaults).
#pragma once

#include <cstdint>
#include <functional>
#include <memory>
#include <string>
#include <vector>

#include "tandem/common/status.h"

namespace tandem::dds {

constexpr char kDefaultMeshTopic[] = "tandem/mesh_blocks";
/// Longest session id the topic's key holds (the service's ids are 16 hex digits).
constexpr size_t kMaxSessionIdLength = 64;

struct DdsOptions {
  int domain_id = 0;                    ///< DDS domain id, 0..230
  std::string topic = kDefaultMeshTopic;
  std::string network_interface;        ///< e.g. "127.0.0.1"; empty = Cyclone's configuration
  /// Validation error names the field.
  Status Validate() const;
};

/// A block as it travels on the topic. `draco` never null; empty = deleted.
struct MeshBlockSample {
  std::string session_id;
  int x = 0, y = 0, z = 0;
  uint64_t version = 0;
  uint64_t generation = 0;
  double lattice_step = 0;
  std::shared_ptr<const std::string> draco;
};

/// Writes a session's changed blocks. Thread-safe.
class MeshPublisher {
 public:
  static StatusOr<std::unique_ptr<MeshPublisher>> Create(const DdsOptions& options);
  ~MeshPublisher();
  MeshPublisher(const MeshPublisher&) = delete;
  MeshPublisher& operator=(const MeshPublisher&) = delete;

  struct Block {
    int x = 0, y = 0, z = 0;
    uint64_t version = 0;
    std::shared_ptr<const std::string> draco;  ///< empty or null = deleted (disposed)
  };
  /// Writes (or disposes) each block of `session_id`.
  Status Publish(const std::string& session_id, double lattice_step, uint64_t generation,
                 const std::vector<Block>& blocks);
  /// Unregisters every live block of the session: readers keep their copy,
  /// late joiners no longer receive it, the writer frees its history.
  Status ForgetSession(const std::string& session_id);

  struct Stats {
    uint64_t written = 0, disposed = 0, bytes = 0;
    size_t live_instances = 0;
  };
  Stats stats() const;
  /// Readers currently matched (discovery is asynchronous).
  int matched_readers() const;

  struct Impl;

 private:
  explicit MeshPublisher(std::unique_ptr<Impl> impl);
  std::unique_ptr<Impl> impl_;
};

/// Follows the topic on its own thread and keeps the current blocks.
class MeshSubscriber {
 public:
  /// Called on the subscriber's thread for each change (draco empty = the
  /// block was disposed). Must not call back into the subscriber's stop.
  using Callback = std::function<void(const MeshBlockSample&)>;

  /// `session_filter` empty = every session.
  static StatusOr<std::unique_ptr<MeshSubscriber>> Create(const DdsOptions& options, std::string session_filter,
                                                          Callback callback = nullptr);
  ~MeshSubscriber();  ///< stops the thread and leaves the domain
  MeshSubscriber(const MeshSubscriber&) = delete;
  MeshSubscriber& operator=(const MeshSubscriber&) = delete;

  /// The blocks held now (non-empty ones), ordered by (session, x, y, z).
  std::vector<MeshBlockSample> Blocks() const;
  size_t num_blocks() const;
  /// Waits until `pred(num_blocks)` holds or `timeout_s` passes; returns pred's last value.
  /// `pred` runs under the subscriber's lock: it must not call the subscriber.
  bool WaitFor(const std::function<bool(size_t num_blocks)>& pred, double timeout_s) const;

  struct Stats {
    uint64_t samples = 0, disposed = 0, bytes = 0;
  };
  Stats stats() const;
  int matched_writers() const;

  struct Impl;

 private:
  explicit MeshSubscriber(std::unique_ptr<Impl> impl);
  std::unique_ptr<Impl> impl_;
};

/// The Cyclone configuration XML DdsOptions::network_interface stands for
/// (exposed for tests and logs); "" when the interface is empty.
std::string CycloneConfigXml(const DdsOptions& options);

}  // namespace tandem::dds
