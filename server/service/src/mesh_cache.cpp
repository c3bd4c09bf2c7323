#include "tandem/service/mesh_cache.h"

namespace tandem::service {

void MeshCache::Publish(uint64_t generation, std::vector<EncodedBlock> blocks) {
  std::vector<Listener> wake;
  std::shared_ptr<const PublishHook> hook;
  std::vector<EncodedBlock> hooked;  // shares the bytes; Publish calls of a session never overlap
  {
    std::lock_guard<std::mutex> lock(mutex_);
    hook = hook_;
    if (hook) hooked = blocks;
    for (EncodedBlock& b : blocks) {
      auto old = version_of_.find(b.index);
      if (old != version_of_.end()) {
        auto it = by_version_.find(Key{old->second, b.index});
        if (it != by_version_.end()) {
          if (!it->second->empty()) {
            --num_blocks_;
            total_bytes_ -= it->second->size();
          }
          by_version_.erase(it);
        }
      } else if (b.draco->empty()) {
        continue;  // deleting a block no viewer ever had
      }
      version_of_[b.index] = b.version;
      if (!b.draco->empty()) {
        ++num_blocks_;
        total_bytes_ += b.draco->size();
      }
      by_version_[Key{b.version, b.index}] = std::move(b.draco);
    }
    if (generation > generation_) generation_ = generation;
    for (auto& [id, l] : listeners_) wake.push_back(l);
  }
  for (Listener& l : wake) l();
  if (hook && !hooked.empty()) (*hook)(generation, hooked);
}

void MeshCache::SetPublishHook(PublishHook hook) {
  std::lock_guard<std::mutex> lock(mutex_);
  hook_ = hook ? std::make_shared<const PublishHook>(std::move(hook)) : nullptr;
}

uint64_t MeshCache::generation() const {
  std::lock_guard<std::mutex> lock(mutex_);
  return generation_;
}

size_t MeshCache::num_blocks() const {
  std::lock_guard<std::mutex> lock(mutex_);
  return num_blocks_;
}

size_t MeshCache::total_bytes() const {
  std::lock_guard<std::mutex> lock(mutex_);
  return total_bytes_;
}

MeshPage MeshCache::Page(const MeshCursor& cursor, uint64_t until, size_t max_bytes, bool skip_deleted) const {
  std::lock_guard<std::mutex> lock(mutex_);
  MeshPage page;
  page.next = cursor;
  const uint64_t bound = until == 0 ? generation_ : std::min(until, generation_);
  size_t bytes = 0;
  auto it = by_version_.upper_bound(Key{cursor.version, cursor.index});
  for (; it != by_version_.end() && it->first.version <= bound; ++it) {
    if (skip_deleted && it->second->empty()) {
      page.next = {it->first.version, it->first.index};
      continue;
    }
    if (!page.blocks.empty() && bytes + it->second->size() > max_bytes) break;
    bytes += it->second->size() + 16;
    page.blocks.push_back({it->first.index, it->first.version, it->second});
    page.next = {it->first.version, it->first.index};
  }
  page.done = it == by_version_.end() || it->first.version > bound;
  // The viewer holds every change up to the version before the next unsent one.
  page.generation = page.done ? bound : (it->first.version > 0 ? it->first.version - 1 : 0);
  return page;
}

std::vector<EncodedBlock> MeshCache::All() const {
  std::lock_guard<std::mutex> lock(mutex_);
  std::vector<EncodedBlock> out;
  out.reserve(num_blocks_);
  for (const auto& [key, bytes] : by_version_) {
    if (!bytes->empty()) out.push_back({key.index, key.version, bytes});
  }
  return out;
}

uint64_t MeshCache::AddListener(Listener listener) {
  std::lock_guard<std::mutex> lock(mutex_);
  const uint64_t id = next_listener_++;
  listeners_[id] = std::move(listener);
  return id;
}

void MeshCache::RemoveListener(uint64_t id) {
  std::lock_guard<std::mutex> lock(mutex_);
  listeners_.erase(id);
}

size_t MeshCache::num_listeners() const {
  std::lock_guard<std::mutex> lock(mutex_);
  return listeners_.size();
}

}  // namespace tandem::service
