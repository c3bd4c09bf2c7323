// The VO link against the real server on loopback, with the real VO on
// rendered frames: when the input jumps to another room the VO loses
// tracking, resets and initialises a new map in an unrelated frame; that
// map goes to a session of its own, and the first session keeps exactly
// the first map's keyframes.
#include "tandem/common/io.h"
#include "tandem/net/vo_link.h"

#include <algorithm>
#include <cstdio>
#include <filesystem>
#include <map>
#include <mutex>
#include <set>

#include <gtest/gtest.h>

#include "service_test_utils.h"
#include "tandem/service/mapping_server.h"
#include "test_utils.h"
#include "vo_test_scene.h"

namespace tandem::net {
namespace {

TEST(VoLinkTest, AVoResetStartsANewSessionAndLeavesTheFirstMapAsItWas) {
  // tests/client/vo_events_test.cpp measured this input: 30 frames of room
  // 1, then 40 of room 2; tracking is lost at frame 30 and the VO
  // re-initialises in room 2.
  constexpr int kFirst = 30, kSecond = 40;
  const auto a = vo::testing::RenderTestSequence(1, kFirst);
  const auto b = vo::testing::RenderTestSequence(2, kSecond);
  ASSERT_EQ(int(a.frames.size()), kFirst);
  ASSERT_EQ(int(b.frames.size()), kSecond);

  const std::string store = tandem::testing::MakeTempDir("vo_link_test");
  service::ServerOptions so;
  so.store_dir = store;
  so.log_events = false;
  auto server = std::make_unique<service::MappingServer>(so);
  ASSERT_TRUE(server->Start("127.0.0.1:0").ok());
  const int port = server->port();

  ClientOptions co;
  co.server_address = "127.0.0.1:" + std::to_string(port);
  co.client_name = "vo_link_test";
  auto client_or = MappingClient::Create(co, a.camera);
  ASSERT_TRUE(client_or.ok()) << client_or.status().ToString();
  std::unique_ptr<MappingClient> client = std::move(*client_or);
  ASSERT_TRUE(client->Open().ok());

  vo::VoOptions vo_options;
  vo_options.verbose = false;
  auto vo_or = vo::VisualOdometry::Create(a.camera, vo_options);
  ASSERT_TRUE(vo_or.ok()) << vo_or.status().ToString();
  std::unique_ptr<vo::VisualOdometry> vo = std::move(*vo_or);

  std::mutex mutex;
  std::map<int, std::set<uint64_t>> ids_by_map;  // VO map index -> keyframe ids
  std::vector<int> next_session_calls;
  auto frames = std::make_shared<RecentFrames>(64);
  VoLinkOptions link;
  link.send_sensor_depth = true;  // the server fuses the rendered depth (depth_source sensor)
  link.on_keyframe_message = [&](const vo::KeyframeMessage& m) {
    std::lock_guard<std::mutex> lock(mutex);
    ids_by_map[m.map_index].insert(uint64_t(m.keyframe_id));
  };
  link.next_session = [&](int map_number) {
    std::lock_guard<std::mutex> lock(mutex);
    next_session_calls.push_back(map_number);
    return NextSession{};  // the default: "vo_link_test-2"
  };
  LinkVisualOdometry(vo.get(), client.get(), frames, link);
  client->Start();

  const double dt = a.frames[1].timestamp - a.frames[0].timestamp;
  size_t index = 0;
  for (const auto* seq : {&a, &b}) {
    const double t0 = seq == &a ? 0.0 : kFirst * dt;
    for (const auto& f : seq->frames) {
      frames->Put(index, nullptr, std::make_shared<const DepthMap>(f.depth));
      vo->AddFrame(f.gray, t0 + f.timestamp, 0.0, index);
      ++index;
    }
  }
  vo->Finish();
  ASSERT_TRUE(client->Finish(120).ok()) << client->stats().last_error;
  const vo::VoStats vs = vo->stats();
  const ClientStats cs = client->stats();
  std::lock_guard<std::mutex> lock(mutex);
  std::printf("resets %zu; keyframes: map 1 %zu, map 2 %zu; sessions %llu; fused %llu, skipped %llu\n", vs.resets,
              ids_by_map[0].size(), ids_by_map[1].size(), static_cast<unsigned long long>(cs.sessions),
              static_cast<unsigned long long>(cs.fused), static_cast<unsigned long long>(cs.skipped));
  ASSERT_EQ(vs.resets, 1u);
  ASSERT_EQ(ids_by_map.size(), 2u);
  ASSERT_GE(ids_by_map[0].size(), 2u);
  ASSERT_GE(ids_by_map[1].size(), 2u);
  EXPECT_LT(*ids_by_map[0].rbegin(), *ids_by_map[1].begin());  // ids keep increasing across the reset
  EXPECT_EQ(next_session_calls, std::vector<int>{2});
  EXPECT_EQ(cs.sessions, 2u);
  EXPECT_EQ(cs.keyframes_rejected, 0u);
  EXPECT_EQ(cs.keyframes_acknowledged, ids_by_map[0].size() + ids_by_map[1].size());
  EXPECT_EQ(cs.errors, 0u) << cs.last_error;

  // Each session holds exactly its map's keyframes.
  const std::vector<SessionCredentials> sessions = client->sessions();
  ASSERT_EQ(sessions.size(), 2u);
  auto stub = service::testing::Connect(port);
  auto held = [&](const SessionCredentials& c, v1::SessionInfo* info) {
    grpc::ClientContext ctx;
    service::testing::SetToken(&ctx, c.token);
    v1::LoadSessionRequest req;
    req.set_session_id(c.session_id);
    v1::OpenSessionResponse resp;
    EXPECT_TRUE(stub->LoadSession(&ctx, req, &resp).ok());
    *info = service::testing::DescribeSession(stub.get(), c.session_id, resp.viewer_token());
    return std::set<uint64_t>(resp.acknowledged_keyframes().begin(), resp.acknowledged_keyframes().end());
  };
  v1::SessionInfo first, second;
  EXPECT_EQ(held(sessions[0], &first), ids_by_map[0]);
  EXPECT_EQ(held(sessions[1], &second), ids_by_map[1]);
  EXPECT_EQ(first.client_name(), "vo_link_test");
  EXPECT_EQ(second.client_name(), "vo_link_test-2");
  EXPECT_GT(first.blocks(), 0u);
  EXPECT_GT(second.blocks(), 0u);
  // The first map was saved when it ended (SaveSession on the switch).
  EXPECT_TRUE(std::filesystem::exists(store + "/" + sessions[0].session_id));
  client.reset();
  server->Shutdown();
  server.reset();
  (void)tandem::RemoveTree(store);
}

}  // namespace
}  // namespace tandem::net
