// Session (session.h) on its own: what a closed session gives back. The
// server-level GPU case (close, then open at once under
// gpu_memory_limit_mib) is in server_placement_test.cpp and needs a GPU.
#include "tandem/service/session.h"

#include <memory>

#include <gtest/gtest.h>

#include "tandem/service/map_backend.h"
#include "tandem/service/placement.h"
#include "test_utils.h"

namespace tandem::service {
namespace {

constexpr int kBlocks = 2000;

// A session with sensor depth and its map on the CPU, placed through
// `placer` (the server's placement book) with the estimate of a map of
// kBlocks blocks on a GPU. No GPU work runs: what is tested is the book.
StatusOr<std::unique_ptr<Session>> MakeSession(const std::string& id, DevicePlacer* placer) {
  MapDefaults defaults;
  defaults.device = MapDevice::kCpu;
  defaults.depth_source = DepthSourceKind::kSensor;
  v1::MapParameters requested;
  requested.set_max_blocks(kBlocks);
  Session::Identity identity;
  identity.id = id;
  const PinholeCamera K{250, 250, 159.5, 119.5, 320, 240};
  SessionPlacer place = [placer](const tsdf::TsdfOptions& map,
                                 const PinholeCamera& camera) -> StatusOr<SessionPlacement> {
    TANDEM_ASSIGN_OR_RETURN(std::shared_ptr<const DevicePlacer::Placement> placed,
                            placer->Place(EstimateSessionGpuBytes(map.max_blocks, camera.width, camera.height,
                                                                  /*map_on_gpu=*/true, 0, 0)));
    SessionPlacement p;  // gpu stays kCpuDevice: the map is on the CPU here
    p.lease = std::move(placed);
    return p;
  };
  return Session::Create(identity, K, requested, defaults, SessionLimits{}, place);
}

TEST(SessionTest, RetireGivesTheGpuShareBackAtOnceWhileTheSessionIsStillHeld) {
  const uint64_t estimate = EstimateSessionGpuBytes(kBlocks, 320, 240, true, 0, 0);
  DevicePlacer placer({{0, 0}}, estimate + estimate / 2);  // room for one such session, not two
  auto a = MakeSession("a", &placer);
  ASSERT_TRUE(a.ok()) << a.status().ToString();
  std::shared_ptr<Session> session = std::move(*a);
  ASSERT_EQ(placer.loads()[0].sessions, 1);
  ASSERT_EQ(placer.loads()[0].accounted_bytes, estimate);
  auto refused = MakeSession("b", &placer);
  ASSERT_FALSE(refused.ok());
  EXPECT_EQ(refused.status().code(), StatusCode::kResourceExhausted) << refused.status().ToString();

  // A stream (or the closing job) still holds the session when it retires.
  std::shared_ptr<Session> held_by_stream = session;
  session->Retire();
  EXPECT_EQ(placer.loads()[0].sessions, 0);
  EXPECT_EQ(placer.loads()[0].accounted_bytes, 0u);
  auto b = MakeSession("b", &placer);
  ASSERT_TRUE(b.ok()) << b.status().ToString();
  EXPECT_EQ(placer.loads()[0].sessions, 1);

  // What the retired session still answers (FillInfo), from what it kept.
  v1::SessionInfo info;
  held_by_stream->FillInfo(&info);
  EXPECT_EQ(info.map().max_blocks(), uint32_t(kBlocks));
  EXPECT_EQ(info.device(), "cpu");
  EXPECT_STREQ(held_by_stream->map_device_name(), "cpu");
  EXPECT_STREQ(held_by_stream->depth_source_name(), "sensor");

  // Retiring again, then dropping the last references, gives nothing back
  // twice: the other session's share stays.
  held_by_stream->Retire();
  session.reset();
  held_by_stream.reset();
  EXPECT_EQ(placer.loads()[0].sessions, 1);
  EXPECT_EQ(placer.loads()[0].accounted_bytes, estimate);
}

// A loaded map takes the server's thread count (map.map_threads), which map
// files do not keep, and its block budget where one is given.
TEST(MapBackendTest, LoadTakesTheThreadCountAndBudget) {
  tsdf::TsdfOptions o;
  o.num_threads = 1;
  o.max_blocks = 3000;
  auto made = MapBackend::Create(o, MapDevice::kCpu);
  ASSERT_TRUE(made.ok()) << made.status().ToString();
  const std::string path = testing::MakeTempDir("map_backend") + "/m.tsdf";
  ASSERT_TRUE((*made)->Save(path).ok());
  auto a = MapBackend::Load(path, MapDevice::kCpu, {}, /*block_budget=*/0, /*num_threads=*/3);
  ASSERT_TRUE(a.ok()) << a.status().ToString();
  EXPECT_EQ((*a)->options().num_threads, 3);
  EXPECT_EQ((*a)->options().max_blocks, 3000);  // as saved
  auto b = MapBackend::Load(path, MapDevice::kCpu, {}, /*block_budget=*/500, /*num_threads=*/2);
  ASSERT_TRUE(b.ok()) << b.status().ToString();
  EXPECT_EQ((*b)->options().num_threads, 2);
  EXPECT_EQ((*b)->options().max_blocks, 500);
  EXPECT_EQ(MapBackend::Load(path, MapDevice::kCpu, {}, 0, -1).status().code(), StatusCode::kInvalidArgument);
}

}  // namespace
}  // namespace tandem::service
