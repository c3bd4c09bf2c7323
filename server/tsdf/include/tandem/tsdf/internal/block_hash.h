// Open-addressing hash map from a block index to an int32 value (a pool
// slot, a count), for the CPU map's hot lookups: linear probing over a
// power-of-two table kept at most half full, backward-shift deletion (no
// tombstones), 16-byte entries, so a lookup is one mix and usually one
// cache line. Not thread-safe for writes; concurrent Find calls are fine.
#pragma once

#include <cstddef>
#include <cstdint>
#include <vector>

#include "tandem/tsdf/types.h"

namespace tandem::tsdf::internal {

class BlockHashMap {
 public:
  static constexpr int32_t kAbsent = -1;

  size_t size() const { return size_; }
  bool empty() const { return size_ == 0; }

  /// The value stored for b, or kAbsent.
  int32_t Find(const BlockIndex& b) const {
    if (size_ == 0) return kAbsent;
    for (size_t i = Home(b);; i = (i + 1) & mask_) {
      const Entry& e = table_[i];
      if (e.value == kAbsent) return kAbsent;
      if (e.x == b.x && e.y == b.y && e.z == b.z) return e.value;
    }
  }

  /// A pointer to b's value (nullptr when absent); valid until the next
  /// Insert or Erase.
  int32_t* FindMutable(const BlockIndex& b) {
    if (size_ == 0) return nullptr;
    for (size_t i = Home(b);; i = (i + 1) & mask_) {
      Entry& e = table_[i];
      if (e.value == kAbsent) return nullptr;
      if (e.x == b.x && e.y == b.y && e.z == b.z) return &e.value;
    }
  }

  /// Stores value (>= 0) for b, replacing any previous value.
  void Insert(const BlockIndex& b, int32_t value) {
    if (2 * (size_ + 1) > table_.size()) Grow();
    for (size_t i = Home(b);; i = (i + 1) & mask_) {
      Entry& e = table_[i];
      if (e.value == kAbsent) {
        e = Entry{b.x, b.y, b.z, value};
        ++size_;
        return;
      }
      if (e.x == b.x && e.y == b.y && e.z == b.z) {
        e.value = value;
        return;
      }
    }
  }

  /// Removes b; false when it was absent.
  bool Erase(const BlockIndex& b) {
    if (size_ == 0) return false;
    size_t i = Home(b);
    for (;; i = (i + 1) & mask_) {
      const Entry& e = table_[i];
      if (e.value == kAbsent) return false;
      if (e.x == b.x && e.y == b.y && e.z == b.z) break;
    }
    // Backward-shift: move later entries of the run into the hole when
    // their home position allows it, so lookups never need tombstones.
    for (size_t j = (i + 1) & mask_;; j = (j + 1) & mask_) {
      Entry& e = table_[j];
      if (e.value == kAbsent) break;
      const size_t home = Home({e.x, e.y, e.z});
      // e may fill hole i if its home is not in the cyclic range (i, j].
      if (((j - home) & mask_) >= ((j - i) & mask_)) {
        table_[i] = e;
        i = j;
      }
    }
    table_[i].value = kAbsent;
    --size_;
    return true;
  }

  void Clear() {
    table_.clear();
    mask_ = 0;
    size_ = 0;
  }

 private:
  struct Entry {
    int32_t x, y, z;
    int32_t value = kAbsent;
  };

  size_t Home(const BlockIndex& b) const {
    uint64_t h = uint64_t(uint32_t(b.x)) * 0x9E3779B97F4A7C15ull ^ uint64_t(uint32_t(b.y)) * 0xC2B2AE3D27D4EB4Full ^
                 uint64_t(uint32_t(b.z)) * 0x165667B19E3779F9ull;
    h ^= h >> 31;
    h *= 0xBF58476D1CE4E5B9ull;
    h ^= h >> 29;
    return size_t(h) & mask_;
  }

  void Grow() {
    std::vector<Entry> old;
    old.swap(table_);
    table_.assign(old.empty() ? 1024 : 2 * old.size(), Entry{});
    mask_ = table_.size() - 1;
    size_ = 0;
    for (const Entry& e : old) {
      if (e.value != kAbsent) Insert({e.x, e.y, e.z}, e.value);
    }
  }

  std::vector<Entry> table_;
  size_t mask_ = 0;
  size_t size_ = 0;
};

/// An insert-only set of 64-bit keys (never UINT64_MAX), linear probing.
class KeySet {
 public:
  explicit KeySet(size_t expected = 1024) {
    size_t cap = 1024;
    while (cap < 2 * expected) cap *= 2;
    table_.assign(cap, kEmptyKey);
    mask_ = cap - 1;
  }
  size_t size() const { return size_; }
  /// True when the key was new.
  bool Insert(uint64_t key) {
    if (2 * (size_ + 1) > table_.size()) Grow();
    for (size_t i = Home(key);; i = (i + 1) & mask_) {
      if (table_[i] == key) return false;
      if (table_[i] == kEmptyKey) {
        table_[i] = key;
        ++size_;
        return true;
      }
    }
  }
  bool Contains(uint64_t key) const {
    for (size_t i = Home(key);; i = (i + 1) & mask_) {
      if (table_[i] == key) return true;
      if (table_[i] == kEmptyKey) return false;
    }
  }
  /// Calls fn(key) for every key, in table order.
  template <typename Fn>
  void ForEach(Fn&& fn) const {
    for (uint64_t k : table_) {
      if (k != kEmptyKey) fn(k);
    }
  }

 private:
  static constexpr uint64_t kEmptyKey = ~uint64_t{0};
  size_t Home(uint64_t k) const {
    k ^= k >> 33;
    k *= 0xFF51AFD7ED558CCDull;
    k ^= k >> 33;
    return size_t(k) & mask_;
  }
  void Grow() {
    std::vector<uint64_t> old;
    old.swap(table_);
    table_.assign(2 * old.size(), kEmptyKey);
    mask_ = table_.size() - 1;
    size_ = 0;
    for (uint64_t k : old) {
      if (k != kEmptyKey) Insert(k);
    }
  }
  std::vector<uint64_t> table_;
  size_t mask_ = 0;
  size_t size_ = 0;
};

}  // namespace tandem::tsdf::internal
