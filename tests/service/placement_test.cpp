// The placement policy and the GPU memory book (placement.h): loads in,
// device out; the limit; the estimate of a session's GPU bytes.
#include "tandem/service/placement.h"

#include <limits>

#include <gtest/gtest.h>

namespace tandem::service {
namespace {

constexpr uint64_t kMiB = uint64_t(1) << 20;

TEST(PlacementTest, DeviceNames) {
  EXPECT_EQ(DeviceName(kCpuDevice), "cpu");
  EXPECT_EQ(DeviceName(0), "cuda:0");
  EXPECT_EQ(DeviceName(3), "cuda:3");
}

TEST(PlacementTest, NoGpuIsTheCpu) {
  auto d = ChooseDevice({}, 100 * kMiB, 0);
  ASSERT_TRUE(d.ok());
  EXPECT_EQ(*d, kCpuDevice);
  // The limit is about GPUs: it does not refuse CPU sessions.
  d = ChooseDevice({}, 100 * kMiB, 1 * kMiB);
  ASSERT_TRUE(d.ok());
  EXPECT_EQ(*d, kCpuDevice);
}

TEST(PlacementTest, OneGpuTakesEverySession) {
  auto d = ChooseDevice({{0, 5, 900 * kMiB}}, 100 * kMiB, 0);
  ASSERT_TRUE(d.ok());
  EXPECT_EQ(*d, 0);
}

TEST(PlacementTest, FewestSessionsFirstThenFewestBytes) {
  // Sessions decide before bytes: GPU 1 has more bytes but fewer sessions.
  auto d = ChooseDevice({{0, 2, 100 * kMiB}, {1, 1, 5000 * kMiB}}, kMiB, 0);
  ASSERT_TRUE(d.ok());
  EXPECT_EQ(*d, 1);
  // Equal sessions: fewer bytes.
  d = ChooseDevice({{0, 1, 300 * kMiB}, {1, 1, 200 * kMiB}, {2, 1, 250 * kMiB}}, kMiB, 0);
  ASSERT_TRUE(d.ok());
  EXPECT_EQ(*d, 1);
}

TEST(PlacementTest, FullTieGoesToTheLowestIndex) {
  // In any order of the list.
  auto d = ChooseDevice({{2, 1, 10 * kMiB}, {1, 1, 10 * kMiB}, {3, 1, 10 * kMiB}}, kMiB, 0);
  ASSERT_TRUE(d.ok());
  EXPECT_EQ(*d, 1);
  d = ChooseDevice({{0, 0, 0}, {1, 0, 0}}, kMiB, 0);
  ASSERT_TRUE(d.ok());
  EXPECT_EQ(*d, 0);
}

TEST(PlacementTest, LimitSkipsGpusWithoutRoom) {
  // GPU 0 is least loaded by sessions but has no room for 300 MiB under 1 GiB.
  auto d = ChooseDevice({{0, 0, 800 * kMiB}, {1, 3, 600 * kMiB}}, 300 * kMiB, 1024 * kMiB);
  ASSERT_TRUE(d.ok());
  EXPECT_EQ(*d, 1);
  // Exactly at the limit fits.
  d = ChooseDevice({{0, 0, 724 * kMiB}}, 300 * kMiB, 1024 * kMiB);
  ASSERT_TRUE(d.ok());
  EXPECT_EQ(*d, 0);
}

TEST(PlacementTest, NoRoomAnywhereIsResourceExhaustedWithTheNumbers) {
  auto d = ChooseDevice({{0, 2, 900 * kMiB}, {1, 1, 950 * kMiB}}, 200 * kMiB, 1024 * kMiB);
  ASSERT_FALSE(d.ok());
  EXPECT_EQ(d.status().code(), StatusCode::kResourceExhausted);
  const std::string& m = d.status().message();
  EXPECT_NE(m.find("needs 200.0 MiB"), std::string::npos) << m;
  EXPECT_NE(m.find("gpu_memory_limit_mib is 1024 MiB per GPU"), std::string::npos) << m;
  EXPECT_NE(m.find("cuda:0 has 900.0 MiB accounted (2 sessions)"), std::string::npos) << m;
  EXPECT_NE(m.find("cuda:1 has 950.0 MiB accounted (1 sessions)"), std::string::npos) << m;
  // A session larger than the limit itself fits nowhere, even on an empty GPU.
  d = ChooseDevice({{0, 0, 0}}, 2048 * kMiB, 1024 * kMiB);
  ASSERT_FALSE(d.ok());
  EXPECT_EQ(d.status().code(), StatusCode::kResourceExhausted);
}

TEST(PlacementTest, UnboundedSessionFitsOnlyWithoutALimit) {
  const uint64_t unbounded = std::numeric_limits<uint64_t>::max();
  auto d = ChooseDevice({{0, 0, 0}}, unbounded, 0);
  ASSERT_TRUE(d.ok());
  EXPECT_EQ(*d, 0);
  d = ChooseDevice({{0, 0, 0}}, unbounded, 1024 * kMiB);
  ASSERT_FALSE(d.ok());
  EXPECT_NE(d.status().message().find("unbounded"), std::string::npos) << d.status().message();
}

TEST(PlacementTest, SessionEstimate) {
  // Map on the GPU: blocks + pixels + fixed allowance; MVS: cached features.
  EXPECT_EQ(EstimateSessionGpuBytes(1000, 640, 480, true, 0, 0),
            1000 * kGpuMapBytesPerBlock + 640 * 480 * kGpuMapBytesPerPixel + kGpuMapFixedBytes);
  EXPECT_EQ(EstimateSessionGpuBytes(1000, 640, 480, true, 8, 5 * kMiB),
            1000 * kGpuMapBytesPerBlock + 640 * 480 * kGpuMapBytesPerPixel + kGpuMapFixedBytes + 40 * kMiB);
  // Map on the CPU: only the MVS features count.
  EXPECT_EQ(EstimateSessionGpuBytes(1000, 640, 480, false, 8, 5 * kMiB), 40 * kMiB);
  EXPECT_EQ(EstimateSessionGpuBytes(0, 640, 480, false, 0, 0), 0u);
  // No block budget on the GPU: unbounded.
  EXPECT_EQ(EstimateSessionGpuBytes(0, 640, 480, true, 0, 0), std::numeric_limits<uint64_t>::max());
  // The default budget (200000 blocks) at 640x480: about 1.2 GiB.
  const uint64_t d = EstimateSessionGpuBytes(200000, 640, 480, true, 0, 0);
  EXPECT_GT(d, 1150 * kMiB);
  EXPECT_LT(d, 1250 * kMiB);
}

TEST(PlacementTest, PlacerSpreadsSessionsAndTakesThemBack) {
  DevicePlacer placer({{0, 100 * kMiB}, {1, 100 * kMiB}}, 0);
  ASSERT_TRUE(placer.has_gpus());
  auto a = placer.Place(10 * kMiB);
  auto b = placer.Place(10 * kMiB);
  auto c = placer.Place(10 * kMiB);
  ASSERT_TRUE(a.ok() && b.ok() && c.ok());
  EXPECT_EQ((*a)->device, 0);
  EXPECT_EQ((*b)->device, 1);
  EXPECT_EQ((*c)->device, 0);  // 1 session each: the tie goes to the lowest index
  std::vector<GpuLoad> loads = placer.loads();
  ASSERT_EQ(loads.size(), 2u);
  EXPECT_EQ(loads[0].sessions, 2);
  EXPECT_EQ(loads[0].accounted_bytes, 120 * kMiB);
  EXPECT_EQ(loads[1].sessions, 1);
  EXPECT_EQ(loads[1].accounted_bytes, 110 * kMiB);
  // Dropping a placement gives its share back; the next session goes there.
  a->reset();
  loads = placer.loads();
  EXPECT_EQ(loads[0].sessions, 1);
  EXPECT_EQ(loads[0].accounted_bytes, 110 * kMiB);
  auto d = placer.Place(5 * kMiB);
  ASSERT_TRUE(d.ok());
  EXPECT_EQ((*d)->device, 0);  // 1 session each, equal bytes: lowest index
}

TEST(PlacementTest, PlacerLimitRefusesAndFreesRoomAgain) {
  DevicePlacer placer({{0, 600 * kMiB}}, 1024 * kMiB);
  auto a = placer.Place(400 * kMiB);
  ASSERT_TRUE(a.ok());
  auto b = placer.Place(100 * kMiB);
  ASSERT_FALSE(b.ok());
  EXPECT_EQ(b.status().code(), StatusCode::kResourceExhausted);
  EXPECT_EQ(placer.loads()[0].sessions, 1);  // a refused session is not counted
  a->reset();
  b = placer.Place(100 * kMiB);
  EXPECT_TRUE(b.ok()) << b.status().message();
}

TEST(PlacementTest, PlacerWithoutGpusPlacesOnTheCpu) {
  DevicePlacer placer({}, 1024 * kMiB);
  EXPECT_FALSE(placer.has_gpus());
  auto p = placer.Place(100000 * kMiB);
  ASSERT_TRUE(p.ok());
  EXPECT_EQ((*p)->device, kCpuDevice);
}

TEST(PlacementTest, PlacementsMayOutliveThePlacer) {
  std::shared_ptr<const DevicePlacer::Placement> kept;
  {
    DevicePlacer placer({{0, 0}}, 0);
    auto p = placer.Place(kMiB);
    ASSERT_TRUE(p.ok());
    kept = *p;
  }
  EXPECT_EQ(kept->device, 0);
  kept.reset();  // releases into the placer's shared state, which it keeps alive
}

}  // namespace
}  // namespace tandem::service
