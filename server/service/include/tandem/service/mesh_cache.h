// The Draco-coded mesh blocks of one session, as viewers receive them.
//
// The scheduler publishes every changed block (bytes = Draco, empty = the
// block was deleted) with the map generation at which it changed. Viewers
// page through the blocks ordered by (version, index): a viewer holds
// generation g once it has every block change with version <= g. A paging
// cursor stays valid while the map changes: a block that changes again gets a
// newer version and so comes again later. Thread-safe.
#pragma once

#include <cstdint>
#include <functional>
#include <map>
#include <memory>
#include <mutex>
#include <string>
#include <unordered_map>
#include <vector>

#include "tandem/tsdf/types.h"

namespace tandem::service {

struct EncodedBlock {
  tsdf::BlockIndex index;
  uint64_t version = 0;
  std::shared_ptr<const std::string> draco;  ///< never null; empty = deleted
};

/// Where a viewer is in the block sequence.
struct MeshCursor {
  uint64_t version = 0;
  tsdf::BlockIndex index{INT32_MIN, INT32_MIN, INT32_MIN};  ///< last block sent at `version`
};

struct MeshPage {
  std::vector<EncodedBlock> blocks;
  MeshCursor next;           ///< cursor after this page
  uint64_t generation = 0;   ///< generation the viewer holds after this page
  bool done = false;         ///< nothing newer than `next` (up to `until`) remains
};

class MeshCache {
 public:
  /// A subscriber's wake-up; called (outside the cache's lock) after Publish.
  using Listener = std::function<void()>;
  /// An external publisher (DDS): called (outside the lock, on the thread
  /// that calls Publish) with each Publish's generation and changed blocks.
  using PublishHook = std::function<void(uint64_t generation, const std::vector<EncodedBlock>& blocks)>;

  /// Replaces the given blocks' entries and sets the generation.
  void Publish(uint64_t generation, std::vector<EncodedBlock> blocks);
  uint64_t generation() const;
  size_t num_blocks() const;  ///< non-empty blocks
  /// Total Draco bytes of the non-empty blocks.
  size_t total_bytes() const;

  /// Blocks after `cursor` with version <= `until` (0 = no bound), up to
  /// about `max_bytes` (at least one block); deleted blocks are left out when
  /// `skip_deleted` (a snapshot for a viewer that holds nothing).
  MeshPage Page(const MeshCursor& cursor, uint64_t until, size_t max_bytes, bool skip_deleted) const;
  /// Every non-empty block (for downloads and tests).
  std::vector<EncodedBlock> All() const;

  /// Registers a listener; returns its id for RemoveListener.
  uint64_t AddListener(Listener listener);
  void RemoveListener(uint64_t id);
  size_t num_listeners() const;

  /// Sets (or clears, with an empty function) the publish hook.
  void SetPublishHook(PublishHook hook);

 private:
  struct Key {
    uint64_t version;
    tsdf::BlockIndex index;
    bool operator<(const Key& o) const { return version != o.version ? version < o.version : index < o.index; }
  };
  mutable std::mutex mutex_;
  std::map<Key, std::shared_ptr<const std::string>> by_version_;
  std::unordered_map<tsdf::BlockIndex, uint64_t, tsdf::BlockIndexHash> version_of_;
  uint64_t generation_ = 0;
  size_t num_blocks_ = 0;
  size_t total_bytes_ = 0;
  std::map<uint64_t, Listener> listeners_;
  uint64_t next_listener_ = 1;
  std::shared_ptr<const PublishHook> hook_;
};

}  // namespace tandem::service
