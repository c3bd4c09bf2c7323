// The CPU map's open-addressing tables against std::map under random
// inserts, overwrites and erases (erase uses backward shifting, the part
// most likely to lose entries).
#include "tandem/tsdf/internal/block_hash.h"

#include <map>
#include <random>
#include <set>

#include <gtest/gtest.h>

namespace tandem::tsdf::internal {
namespace {

TEST(BlockHashMapTest, MatchesStdMapUnderRandomInsertsAndErases) {
  std::mt19937 rng(7);
  std::uniform_int_distribution<int> coord(-20, 20);  // small range: many collisions and re-inserts
  BlockHashMap map;
  std::map<BlockIndex, int32_t> reference;
  for (int step = 0; step < 200000; ++step) {
    const BlockIndex b{coord(rng), coord(rng), coord(rng)};
    if (rng() % 3 == 0) {
      EXPECT_EQ(map.Erase(b), reference.erase(b) == 1);
    } else {
      const int32_t value = int32_t(rng() % 1000);
      map.Insert(b, value);
      reference[b] = value;
    }
    if (step % 20000 == 0) {
      ASSERT_EQ(map.size(), reference.size());
      for (int x = -20; x <= 20; ++x) {
        for (int y = -20; y <= 20; ++y) {
          for (int z = -20; z <= 20; ++z) {
            const auto it = reference.find({x, y, z});
            ASSERT_EQ(map.Find({x, y, z}), it == reference.end() ? BlockHashMap::kAbsent : it->second)
                << x << " " << y << " " << z << " at step " << step;
          }
        }
      }
    }
  }
  int32_t* v = map.FindMutable(reference.begin()->first);
  ASSERT_NE(v, nullptr);
  *v = 12345;
  EXPECT_EQ(map.Find(reference.begin()->first), 12345);
  EXPECT_EQ(map.FindMutable({1000, 1000, 1000}), nullptr);
  map.Clear();
  EXPECT_EQ(map.size(), 0u);
  EXPECT_EQ(map.Find(reference.begin()->first), BlockHashMap::kAbsent);
}

TEST(KeySetTest, InsertsEachKeyOnceAndGrows) {
  KeySet set(4);
  std::set<uint64_t> reference;
  std::mt19937_64 rng(3);
  for (int i = 0; i < 50000; ++i) {
    const uint64_t key = rng() % 20000;
    EXPECT_EQ(set.Insert(key), reference.insert(key).second);
  }
  EXPECT_EQ(set.size(), reference.size());
  size_t seen = 0;
  set.ForEach([&](uint64_t k) {
    EXPECT_TRUE(reference.count(k));
    ++seen;
  });
  EXPECT_EQ(seen, reference.size());
  EXPECT_TRUE(set.Contains(*reference.begin()));
  EXPECT_FALSE(set.Contains(20001));
}

}  // namespace
}  // namespace tandem::tsdf::internal
