// MappingClient and the gRPC mesh follower against the real server on
// loopback: a session streamed through the client, a server restart in the
// middle (reconnect, resume, resend), keyframes over the server's byte-rate
// limit (kept and retried after the server's retry_after_s; with an older
// server that sends none, after a growing back-off), refusals for good (bad
// input, a keyframe larger than the rate limit lets through, a full
// session, not resent after a reconnect either; a resume the restarted server refuses for good ends the
// client at once), a window refused for a full server queue (resent), a new
// session for a new map (StartNewSession), marginalisation notices the
// server lost (written again on resume), and the mesh lattice a
// follower takes from the server. Late viewers over gRPC and DDS are tested as processes
// (tests/system/viewer_processes_test.cpp).
#include "tandem/net/mapping_client.h"


#include <chrono>
#include <cmath>
#include <condition_variable>
#include <cstdio>
#include <filesystem>
#include <functional>
#include <map>
#include <mutex>
#include <set>
#include <sstream>
#include <thread>
#include <tuple>

#include <gtest/gtest.h>

#include "service_test_utils.h"
#include "tandem/common/io.h"
#include "tandem/mesh/mesh_codec.h"
#include "tandem/net/mesh_follower.h"
#include "tandem/service/mapping_server.h"
#include "test_utils.h"

namespace tandem::net {
namespace {

using service::testing::Sequence;

double Seconds(std::chrono::steady_clock::time_point t0) {
  return std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
}

// Polls `done` every `poll_ms` until it holds or `seconds` have passed.
void WaitUntil(const std::function<bool()>& done, double seconds, int poll_ms = 20) {
  const auto t0 = std::chrono::steady_clock::now();
  while (!done() && Seconds(t0) < seconds) std::this_thread::sleep_for(std::chrono::milliseconds(poll_ms));
}

class MappingClientTest : public ::testing::Test {
 protected:
  static void SetUpTestSuite() { seq_ = new Sequence(service::testing::MakeSequence(3, 10)); }
  static void TearDownTestSuite() { delete seq_; }

  void SetUp() override { store_ = tandem::testing::MakeTempDir("mapping_client_test"); }
  void TearDown() override {
    server_.reset();
    (void)tandem::RemoveTree(store_);
  }
  void StartServer(const std::string& address = "127.0.0.1:0") {
    service::ServerOptions o;
    o.store_dir = store_;
    if (max_bytes_per_s_ > 0) {
      o.session.max_bytes_per_s = max_bytes_per_s_;
      o.session.burst_s = burst_s_;
    }
    o.log_events = false;
    o.mesh_observer = observer_;
    if (steps_per_voxel_ > 0) o.map.mesh_steps_per_voxel = steps_per_voxel_;
    if (configure_) configure_(&o);
    server_ = std::make_unique<service::MappingServer>(o);
    ASSERT_TRUE(server_->Start(address).ok());
    port_ = server_->port();
  }
  std::unique_ptr<MappingClient> MakeClient() {
    ClientOptions o;
    o.server_address = "127.0.0.1:" + std::to_string(port_);
    o.initial_backoff_s = 0.05;
    o.max_backoff_s = 0.5;
    auto c = MappingClient::Create(o, seq_->camera);
    EXPECT_TRUE(c.ok()) << c.status().ToString();
    return c.ok() ? std::move(*c) : nullptr;
  }
  // Keyframe i (id i + 1) with its window (up to 7 members) and the
  // marginalisation of the member that left, as the VO link sends them.
  static KeyframeUpload Upload(size_t i) {
    KeyframeUpload kf;
    kf.id = i + 1;
    kf.timestamp = double(i);
    kf.image = std::make_shared<const ImageRgb>(seq_->frames[i].rgb);
    kf.sensor_depth = std::make_shared<const DepthMap>(seq_->frames[i].depth);
    kf.T_world_cam = seq_->poses[i];
    return kf;
  }
  static void Feed(MappingClient* c, size_t i) {
    c->AddKeyframe(Upload(i));
    if (i >= 7) c->Marginalize({i - 7 + 1});
    std::vector<WindowMemberPose> w;
    for (size_t k = i >= 6 ? i - 6 : 0; k <= i; ++k) w.push_back({k + 1, seq_->poses[k], 0, 0});
    c->UpdateWindow(w);
  }
  v1::SessionInfo Describe(const SessionCredentials& c) {
    return service::testing::DescribeSession(service::testing::Connect(port_).get(), c.session_id, c.viewer_token);
  }

  static Sequence* seq_;
  std::string store_;
  service::MeshObserver observer_;
  std::unique_ptr<service::MappingServer> server_;
  int port_ = 0;
  int steps_per_voxel_ = 0;  // 0: the server default
  double max_bytes_per_s_ = 0, burst_s_ = 1;  // 0: the server's default rate limit
  std::function<void(service::ServerOptions*)> configure_;  // last word on the server's options
};

// What a client's event callback saw, with arrival times.
struct EventLog {
  std::mutex mutex;
  std::condition_variable cv;
  std::vector<std::pair<ClientEvent, std::chrono::steady_clock::time_point>> events;
  void Attach(MappingClient* c) {
    c->SetEventCallback([this](const ClientEvent& e) {
      std::lock_guard<std::mutex> lock(mutex);
      events.emplace_back(e, std::chrono::steady_clock::now());
      cv.notify_all();
    });
  }
  std::vector<std::pair<ClientEvent, std::chrono::steady_clock::time_point>> Of(ClientEvent::Kind kind) {
    std::lock_guard<std::mutex> lock(mutex);
    std::vector<std::pair<ClientEvent, std::chrono::steady_clock::time_point>> out;
    for (const auto& e : events) {
      if (e.first.kind == kind) out.push_back(e);
    }
    return out;
  }
};

// Opens `client` (null when it could not be made: then null again), sends
// its events to `log` and starts it.
std::unique_ptr<MappingClient> OpenAndStart(std::unique_ptr<MappingClient> client, EventLog* log) {
  if (!client) return nullptr;
  if (Status st = client->Open(); !st.ok()) {
    ADD_FAILURE() << "Open: " << st.ToString();
    return nullptr;
  }
  log->Attach(client.get());
  client->Start();
  return client;
}

// The final map status of every keyframe a session holds (LoadSession, with
// the read-write token).
std::map<uint64_t, v1::KeyframeStatus::Code> KeyframeStates(int port, const SessionCredentials& c,
                                                            std::vector<uint64_t>* held = nullptr) {
  grpc::ClientContext ctx;
  service::testing::SetToken(&ctx, c.token);
  v1::LoadSessionRequest req;
  req.set_session_id(c.session_id);
  v1::OpenSessionResponse resp;
  EXPECT_TRUE(service::testing::Connect(port)->LoadSession(&ctx, req, &resp).ok());
  std::map<uint64_t, v1::KeyframeStatus::Code> states;
  for (const v1::KeyframeStatus& k : resp.keyframe_states()) states[k.keyframe_id()] = k.code();
  if (held) held->assign(resp.acknowledged_keyframes().begin(), resp.acknowledged_keyframes().end());
  return states;
}
Sequence* MappingClientTest::seq_ = nullptr;

TEST_F(MappingClientTest, StreamsASessionAndDeliversRenderedDepth) {
  StartServer();
  auto client = MakeClient();
  ASSERT_TRUE(client);
  ASSERT_TRUE(client->Open().ok());
  std::mutex mutex;
  std::vector<std::pair<uint64_t, DepthMap>> depths;
  client->SetDepthCallback([&](uint64_t id, const SE3&, DepthMap d) {
    std::lock_guard<std::mutex> lock(mutex);
    depths.emplace_back(id, std::move(d));
  });
  client->Start();
  const auto t0 = std::chrono::steady_clock::now();
  for (size_t i = 0; i < seq_->frames.size(); ++i) {
    const auto before = std::chrono::steady_clock::now();
    Feed(client.get(), i);
    // Queueing only: the caller (the VO) never waits for the network.
    EXPECT_LT(Seconds(before), 0.05);
    std::this_thread::sleep_for(std::chrono::milliseconds(150));
  }
  ASSERT_TRUE(client->Finish(60).ok());
  const double wall = Seconds(t0);
  const ClientStats s = client->stats();
  std::printf("10 keyframes: up %s (%s/s), down %s (%s/s), depth rtt mean %.0f ms, fused %llu, skipped %llu\n",
              HumanBytes(double(s.bytes_up)).c_str(), HumanBytes(s.bytes_up / wall).c_str(),
              HumanBytes(double(s.bytes_down)).c_str(), HumanBytes(s.bytes_down / wall).c_str(), s.depth_rtt_ms_mean,
              static_cast<unsigned long long>(s.fused), static_cast<unsigned long long>(s.skipped));
  EXPECT_EQ(s.keyframes_acknowledged, 10u);
  EXPECT_EQ(s.pending_keyframes, 0u);
  EXPECT_EQ(s.keyframes_rejected, 0u);
  EXPECT_EQ(s.errors, 0u) << s.last_error;
  // Every window went out; the server fuses or skips each (latest wins
  // while its map work is slower than 150 ms a keyframe) and sends depth
  // after each fusion.
  EXPECT_EQ(s.windows_written + s.windows_coalesced, 10u);
  EXPECT_GE(s.fused + s.skipped, s.windows_written);
  // Each keyframe got a final status (the newest: skipped at the end).
  EXPECT_EQ(s.keyframes_with_final_status, 10u);
  EXPECT_GE(s.fused, 2u);
  EXPECT_EQ(s.depths_received, s.fused);
  EXPECT_GT(s.depth_rtt_ms_mean, 0.0);
  const v1::SessionInfo info = Describe(client->credentials());
  EXPECT_EQ(info.keyframes(), 10u);
  EXPECT_GT(info.blocks(), 50u);
  // Rendered depth is in the keyframe's camera and matches the scene.
  std::lock_guard<std::mutex> lock(mutex);
  ASSERT_FALSE(depths.empty());
  const auto& [id, d] = depths.back();
  ASSERT_EQ(d.width(), seq_->camera.width);
  ASSERT_EQ(d.height(), seq_->camera.height);
  const DepthMap& truth = seq_->frames[id - 1].depth;
  size_t close = 0, valid = 0;
  for (size_t p = 0; p < d.size(); ++p) {
    if (!IsValidDepth(d.data()[p]) || !IsValidDepth(truth.data()[p])) continue;
    ++valid;
    if (std::abs(d.data()[p] - truth.data()[p]) < 0.03) ++close;
  }
  EXPECT_GT(valid, d.size() / 3);
  EXPECT_GT(double(close) / double(valid), 0.9);
}

TEST_F(MappingClientTest, ReconnectsAfterServerRestartAndResendsWhatWasNotStored) {
  StartServer();
  const int port = port_;
  auto client = MakeClient();
  ASSERT_TRUE(client);
  ASSERT_TRUE(client->Open().ok());
  const SessionCredentials first = client->credentials();
  int credential_changes = 0;
  client->SetCredentialsCallback([&](const SessionCredentials&) { ++credential_changes; });
  client->Start();
  for (size_t i = 0; i < 4; ++i) Feed(client.get(), i);
  WaitUntil([&] { return client->stats().keyframes_acknowledged >= 4; }, 20);
  ASSERT_EQ(client->stats().keyframes_acknowledged, 4u);
  // The server goes away (saving the session); the VO goes on meanwhile.
  server_->Shutdown();
  server_.reset();
  for (size_t i = 4; i < 8; ++i) Feed(client.get(), i);
  std::this_thread::sleep_for(std::chrono::milliseconds(600));
  EXPECT_FALSE(client->stats().connected);
  EXPECT_EQ(client->stats().pending_keyframes, 4u);
  const auto down = std::chrono::steady_clock::now();
  StartServer("127.0.0.1:" + std::to_string(port));
  for (size_t i = 8; i < 10; ++i) Feed(client.get(), i);
  ASSERT_TRUE(client->Finish(60).ok()) << client->stats().last_error;
  std::printf("resumed and drained 6 keyframes %.2f s after the restart\n", Seconds(down));
  const ClientStats s = client->stats();
  EXPECT_GE(s.reconnects, 1u);
  EXPECT_EQ(s.keyframes_acknowledged, 10u);
  EXPECT_EQ(s.keyframes_rejected, 0u);
  // The restarted server loaded the saved session and issued new tokens.
  const SessionCredentials now = client->credentials();
  EXPECT_EQ(now.session_id, first.session_id);
  EXPECT_NE(now.token, first.token);
  EXPECT_EQ(credential_changes, 1);
  EXPECT_EQ(Describe(now).keyframes(), 10u);
  // Windows lost with the first server were resent: every keyframe has a
  // final status, on the client and on the server.
  EXPECT_EQ(s.keyframes_with_final_status, 10u) << "windows resent " << s.windows_resent;
  grpc::ClientContext ctx;
  service::testing::SetToken(&ctx, now.token);
  v1::LoadSessionRequest req;
  req.set_session_id(now.session_id);
  v1::OpenSessionResponse resp;
  ASSERT_TRUE(service::testing::Connect(port_)->LoadSession(&ctx, req, &resp).ok());
  EXPECT_EQ(resp.keyframe_states_size(), 10);
}

// The server's byte-rate limit (a token bucket of max_bytes_per_s, burst_s
// seconds deep) refuses keyframes that come faster: RESOURCE_EXHAUSTED for
// the keyframe with retry_after_s, the time until the bucket holds it. The
// client keeps each one and writes it again no sooner than that, so each is
// refused once and then stored; none is lost, the windows stay consistent
// (no NOT_FOUND) and the ids reach the server in order.
TEST_F(MappingClientTest, RateLimitedKeyframesWaitTheServersRetryAfterAndNoneIsLost) {
  // The largest keyframe message (320x240 JPEG + 16-bit depth PNG): 40 kB.
  double kf_bytes = 0;
  for (size_t i = 0; i < seq_->frames.size(); ++i) {
    kf_bytes = std::max(kf_bytes, double(service::testing::KeyframeMessage(*seq_, i, i + 1).ByteSizeLong()));
  }
  // 1 keyframe a second, slower than the server maps one (0.5 s on a
  // loaded 2-core machine), so that the rate, not the map, paces them; the
  // bucket holds 1.25 (the first passes at once; none is too large to pass).
  max_bytes_per_s_ = kf_bytes;
  burst_s_ = 1.25;
  StartServer();
  EventLog log;
  auto client = OpenAndStart(MakeClient(), &log);  // retry back-off floor 0.05 s
  ASSERT_TRUE(client);
  const auto t0 = std::chrono::steady_clock::now();
  // The VO hands in 6 at once (5 s of the allowed rate).
  constexpr size_t kKeyframes = 6;
  for (size_t i = 0; i < kKeyframes; ++i) Feed(client.get(), i);
  ASSERT_TRUE(client->Finish(60).ok()) << client->stats().last_error;
  const double wall = Seconds(t0);
  const ClientStats s = client->stats();
  std::printf("%.0f B a keyframe at %.0f B/s: 6 keyframes in %.2f s, %llu refusals, %llu retries, waits up to "
              "%.2f s, fused %llu, skipped %llu\n",
              kf_bytes, max_bytes_per_s_, wall, static_cast<unsigned long long>(s.keyframe_refusals),
              static_cast<unsigned long long>(s.keyframes_retried), s.retry_delay_s_max,
              static_cast<unsigned long long>(s.fused), static_cast<unsigned long long>(s.skipped));
  // None lost: every keyframe stored, none rejected or dropped.
  EXPECT_EQ(s.keyframes_acknowledged, kKeyframes);
  EXPECT_EQ(s.keyframes_rejected, 0u);
  EXPECT_EQ(s.keyframes_dropped, 0u);
  EXPECT_EQ(s.pending_keyframes, 0u);
  EXPECT_EQ(s.errors, 0u) << s.last_error;  // no window named a keyframe the server lacked
  EXPECT_EQ(Describe(client->credentials()).keyframes(), kKeyframes);
  // The limit bit: the 5 keyframes after the first need 3.75 s at the rate
  // (a fifth off for the differing sizes).
  EXPECT_GE(wall, 3.0);
  EXPECT_EQ(s.keyframes_retried, s.keyframe_refusals);  // every refusal was followed by one resend
  // Each keyframe got a final status, and every reference was fused or
  // skipped by latest wins; no map error.
  EXPECT_EQ(s.keyframes_with_final_status, kKeyframes);
  const auto states = KeyframeStates(port_, client->credentials());
  EXPECT_EQ(states.size(), kKeyframes);
  for (const auto& [id, code] : states) EXPECT_NE(code, v1::KeyframeStatus::CODE_ERROR) << "keyframe " << id;
  EXPECT_GE(s.fused, 2u);
  // Each of keyframes 2..6 was refused exactly once: the resend after the
  // server's retry_after_s found the bucket full enough (an earlier one
  // would have been refused again). The wait was max(retry_after_s, 0.05),
  // and the next refusal (of the next keyframe, written once this one was
  // stored) came no sooner than that after it.
  const auto retries = log.Of(ClientEvent::Kind::kKeyframeRetry);
  ASSERT_EQ(retries.size(), s.keyframe_refusals);
  ASSERT_EQ(retries.size(), kKeyframes - 1);
  for (size_t k = 0; k < retries.size(); ++k) {
    const auto& [e, t] = retries[k];
    std::printf("  %5.2f s: keyframe %llu refused (%d), retry_after_s %.3f, next write after %.3f s\n",
                std::chrono::duration<double>(t - t0).count(), static_cast<unsigned long long>(e.keyframe_id),
                e.attempt, e.retry_after_s, e.delay_s);
    EXPECT_EQ(e.keyframe_id, k + 2);
    EXPECT_EQ(e.attempt, 1);
    EXPECT_GT(e.retry_after_s, 0.0);
    EXPECT_DOUBLE_EQ(e.delay_s, std::max(e.retry_after_s, 0.05));
    EXPECT_NE(e.message.find("rate limit"), std::string::npos) << e.message;
    if (k + 1 < retries.size()) {
      const double gap = std::chrono::duration<double>(retries[k + 1].second - t).count();
      EXPECT_GE(gap, e.delay_s - 0.01) << "keyframe " << e.keyframe_id;
    }
  }
  EXPECT_GT(s.retry_delay_s_max, 0.3);
}

// A minimal server older than KeyframeStatus.retry_after_s: it refuses each
// keyframe's first `refusals` writes with RESOURCE_EXHAUSTED and no hint
// (as servers did for their byte-rate limit), then stores it; windows are
// answered CODE_FUSED for their reference.
class OlderServer final : public v1::Mapping::Service {
 public:
  explicit OlderServer(int refusals) : refusals_(refusals) {}
  grpc::Status OpenSession(grpc::ServerContext*, const v1::OpenSessionRequest*, v1::OpenSessionResponse* resp) override {
    resp->set_session_id("0123456789abcdef0123456789abcdef");
    resp->set_token(std::string(32, 'a'));
    resp->set_viewer_token(std::string(32, 'b'));
    resp->set_protocol_version(1);
    return grpc::Status::OK;
  }
  grpc::Status Track(grpc::ServerContext*,
                     grpc::ServerReaderWriter<v1::ServerMessage, v1::ClientMessage>* stream) override {
    v1::ClientMessage in;
    std::map<uint64_t, int> refused;
    while (stream->Read(&in)) {
      v1::ServerMessage out;
      v1::KeyframeStatus* st = out.mutable_status();
      if (in.has_keyframe()) {
        st->set_keyframe_id(in.keyframe().id());
        if (refused[in.keyframe().id()]++ < refusals_) {
          st->set_code(v1::KeyframeStatus::CODE_ERROR);
          st->set_error_code(int(grpc::StatusCode::RESOURCE_EXHAUSTED));
          st->set_message("over the session's rate limit; resend later");
        } else {
          st->set_code(v1::KeyframeStatus::CODE_RECEIVED);
        }
      } else if (in.has_window() && in.window().members_size() > 0) {
        const int n = in.window().members_size();
        st->set_keyframe_id(in.window().members(n >= 2 ? n - 2 : 0).keyframe_id());
        st->set_code(v1::KeyframeStatus::CODE_FUSED);
      } else {
        continue;
      }
      stream->Write(out);
    }
    return grpc::Status::OK;
  }

 private:
  const int refusals_;
};

// With a server that sends no retry_after_s, a RESOURCE_EXHAUSTED refusal
// of a keyframe still passes: the client's own back-off (retry_backoff_s,
// doubling per refusal of the same keyframe; the next keyframe's chain
// starts from half the last delay that got through).
TEST_F(MappingClientTest, AnOlderServersRefusalsWithoutRetryAfterGetTheGrowingBackoff) {
  OlderServer older(3);
  grpc::ServerBuilder builder;
  builder.AddListeningPort("127.0.0.1:0", grpc::InsecureServerCredentials(), &port_);
  builder.RegisterService(&older);
  std::unique_ptr<grpc::Server> server = builder.BuildAndStart();
  ASSERT_TRUE(server && port_ > 0);
  EventLog log;
  auto client = OpenAndStart(MakeClient(), &log);
  ASSERT_TRUE(client);
  for (size_t i = 0; i < 2; ++i) Feed(client.get(), i);
  ASSERT_TRUE(client->Finish(30).ok()) << client->stats().last_error;
  const ClientStats s = client->stats();
  EXPECT_EQ(s.keyframes_acknowledged, 2u);
  EXPECT_EQ(s.keyframes_rejected, 0u);
  EXPECT_EQ(s.keyframe_refusals, 6u);
  const auto retries = log.Of(ClientEvent::Kind::kKeyframeRetry);
  ASSERT_EQ(retries.size(), 6u);
  const double want[6] = {0.05, 0.1, 0.2, 0.1, 0.2, 0.4};
  for (size_t k = 0; k < retries.size(); ++k) {
    const ClientEvent& e = retries[k].first;
    EXPECT_EQ(e.keyframe_id, k / 3 + 1);
    EXPECT_EQ(e.attempt, int(k % 3) + 1);
    EXPECT_EQ(e.retry_after_s, 0.0);
    EXPECT_NEAR(e.delay_s, want[k], 1e-9) << "refusal " << k;
    if (k % 3 != 2) {  // the next refusal of the same keyframe came no sooner than the delay
      const double gap = std::chrono::duration<double>(retries[k + 1].second - retries[k].second).count();
      EXPECT_GE(gap, e.delay_s - 0.01) << "refusal " << k;
    }
  }
  client.reset();
  server->Shutdown();
}

// A keyframe larger than the session's byte-rate limit ever lets through
// (max_bytes_per_s x burst_s) is refused for good: reported once with its
// size and the limit, never written again; the keyframes around it go on.
TEST_F(MappingClientTest, AnOversizedKeyframeIsRefusedOnceForGood) {
  double kf_bytes = 0;
  for (size_t i = 0; i < 3; ++i) {
    kf_bytes = std::max(kf_bytes, double(service::testing::KeyframeMessage(*seq_, i, i + 1).ByteSizeLong()));
  }
  max_bytes_per_s_ = 1.5 * kf_bytes;
  burst_s_ = 1;
  StartServer();
  EventLog log;
  auto client = OpenAndStart(MakeClient(), &log);
  ASSERT_TRUE(client);
  // Keyframe 2's image is noise: its JPEG is several times a scene's.
  ImageRgb noise(seq_->camera.width, seq_->camera.height);
  uint32_t x = 12345;
  for (int v = 0; v < noise.height(); ++v) {
    for (int u = 0; u < noise.width(); ++u) {
      uint8_t* rgb[3] = {&noise(u, v).r, &noise(u, v).g, &noise(u, v).b};
      for (uint8_t* c : rgb) {
        x = x * 1664525u + 1013904223u;
        *c = uint8_t(x >> 24);
      }
    }
  }
  Feed(client.get(), 0);
  KeyframeUpload big = Upload(1);
  big.image = std::make_shared<const ImageRgb>(noise);
  client->AddKeyframe(big);
  Feed(client.get(), 2);
  ASSERT_TRUE(client->Finish(30).ok()) << client->stats().last_error;
  const ClientStats s = client->stats();
  EXPECT_EQ(s.keyframes_rejected, 1u);
  EXPECT_EQ(s.keyframes_acknowledged, 2u);
  const auto rejected = log.Of(ClientEvent::Kind::kKeyframeRejected);
  ASSERT_EQ(rejected.size(), 1u);
  EXPECT_EQ(rejected[0].first.keyframe_id, 2u);
  char cap_text[48];
  std::snprintf(cap_text, sizeof cap_text, "%.0f bytes", max_bytes_per_s_ * burst_s_);
  EXPECT_NE(rejected[0].first.message.find(cap_text), std::string::npos) << rejected[0].first.message;
  EXPECT_NE(rejected[0].first.message.find("bytes, more than"), std::string::npos) << rejected[0].first.message;
  for (const auto& [e, t] : log.Of(ClientEvent::Kind::kKeyframeRetry)) EXPECT_NE(e.keyframe_id, 2u) << e.message;
  std::vector<uint64_t> held;
  KeyframeStates(port_, client->credentials(), &held);
  EXPECT_EQ(held, (std::vector<uint64_t>{1, 3}));
}

// A session at its keyframe limit stores no more: each keyframe after it is
// refused for good (FAILED_PRECONDITION), once, and Finish returns instead
// of retrying until its timeout.
TEST_F(MappingClientTest, AFullSessionRefusesFurtherKeyframesOnceForGood) {
  configure_ = [](service::ServerOptions* o) { o->session.max_keyframes = 2; };
  StartServer();
  EventLog log;
  auto client = OpenAndStart(MakeClient(), &log);
  ASSERT_TRUE(client);
  for (size_t i = 0; i < 4; ++i) Feed(client.get(), i);
  const auto t0 = std::chrono::steady_clock::now();
  ASSERT_TRUE(client->Finish(30).ok()) << client->stats().last_error;
  EXPECT_LT(Seconds(t0), 20.0);
  const ClientStats s = client->stats();
  EXPECT_EQ(s.keyframes_acknowledged, 2u);
  EXPECT_EQ(s.keyframes_rejected, 2u);
  EXPECT_EQ(s.keyframes_written, 4u);  // each once
  EXPECT_EQ(s.keyframe_refusals, 0u);
  EXPECT_EQ(s.errors, 0u) << s.last_error;  // no window named a refused keyframe
  const auto rejected = log.Of(ClientEvent::Kind::kKeyframeRejected);
  ASSERT_EQ(rejected.size(), 2u);
  for (size_t k = 0; k < 2; ++k) {
    EXPECT_EQ(rejected[k].first.keyframe_id, k + 3);
    EXPECT_NE(rejected[k].first.message.find("limit of 2 keyframes"), std::string::npos) << rejected[k].first.message;
  }
}

// A keyframe refused for good by a full session is not written again when
// the stream is resumed either (here after a server restart): the resend
// covers keyframes without an answer, not refused ones; later keyframes go
// once each and are refused in turn.
TEST_F(MappingClientTest, AFullSessionsRefusedKeyframesAreNotResentAfterAReconnect) {
  configure_ = [](service::ServerOptions* o) { o->session.max_keyframes = 2; };
  StartServer();
  const int port = port_;
  EventLog log;
  auto client = OpenAndStart(MakeClient(), &log);
  ASSERT_TRUE(client);
  for (size_t i = 0; i < 4; ++i) Feed(client.get(), i);
  WaitUntil([&] { return client->stats().keyframes_rejected >= 2; }, 20);
  ASSERT_EQ(client->stats().keyframes_rejected, 2u);
  server_->Shutdown();
  server_.reset();
  StartServer("127.0.0.1:" + std::to_string(port));
  for (size_t i = 4; i < 6; ++i) Feed(client.get(), i);
  ASSERT_TRUE(client->Finish(30).ok()) << client->stats().last_error;
  const ClientStats s = client->stats();
  EXPECT_GE(s.reconnects, 1u);
  EXPECT_EQ(s.keyframes_acknowledged, 2u);
  EXPECT_EQ(s.keyframes_rejected, 4u);
  EXPECT_EQ(s.keyframes_written, 6u);  // each once: 3 and 4 not again after the reconnect
  EXPECT_EQ(s.keyframes_resent, 0u);
  const auto rejected = log.Of(ClientEvent::Kind::kKeyframeRejected);
  ASSERT_EQ(rejected.size(), 4u);
  for (size_t k = 0; k < rejected.size(); ++k) EXPECT_EQ(rejected[k].first.keyframe_id, k + 3);
  std::vector<uint64_t> held;
  KeyframeStates(port_, client->credentials(), &held);
  EXPECT_EQ(held, (std::vector<uint64_t>{1, 2}));
}

// A resume the server refuses in a way no retry changes (LoadSession:
// FAILED_PRECONDITION, here a saved map holding more blocks than the
// restarted server's session.max_blocks) ends the client at once: Finish
// returns that refusal, with the server's reason, instead of backing off
// until its timeout (keyframes refused for good by a full session follow the
// same rule).
TEST_F(MappingClientTest, AResumeRefusedForGoodEndsTheClientWithTheServersReason) {
  StartServer();
  const int port = port_;
  auto client = MakeClient();
  ASSERT_TRUE(client);
  ASSERT_TRUE(client->Open().ok());
  const SessionCredentials creds = client->credentials();
  client->Start();
  for (size_t i = 0; i < 4; ++i) Feed(client.get(), i);
  WaitUntil(
      [&] {
        const ClientStats s = client->stats();
        return s.keyframes_acknowledged >= 4 && s.keyframes_with_final_status >= 3;
      },
      30);
  ASSERT_EQ(client->stats().keyframes_acknowledged, 4u);
  ASSERT_GE(client->stats().fused, 1u);
  ASSERT_GT(Describe(creds).blocks(), 1u);  // more than the restarted server's limit
  // The server goes away (saving the session) and comes back with a lower block limit.
  server_->Shutdown();
  server_.reset();
  configure_ = [](service::ServerOptions* o) { o->session.max_blocks = 1; };
  StartServer("127.0.0.1:" + std::to_string(port));
  const auto restarted = std::chrono::steady_clock::now();
  const Status finished = client->Finish(30);
  const double took = Seconds(restarted);
  std::printf("Finish returned %.2f s after the restart: %s\n", took, finished.ToString().c_str());
  EXPECT_LT(took, 5.0);  // not Finish's timeout
  EXPECT_EQ(finished.code(), StatusCode::kFailedPrecondition) << finished.ToString();
  const std::string why = finished.message();
  EXPECT_NE(why.find("cannot resume session " + creds.session_id), std::string::npos) << why;
  EXPECT_NE(why.find("LoadSession: FAILED_PRECONDITION"), std::string::npos) << why;
  EXPECT_NE(why.find("its saved map holds "), std::string::npos) << why;
  EXPECT_NE(why.find(" TSDF blocks, more than this server's limit of 1 "), std::string::npos) << why;
  EXPECT_NE(why.find("session.max_blocks"), std::string::npos) << why;
  const ClientStats s = client->stats();
  EXPECT_GE(s.reconnects, 1u);
  EXPECT_NE(s.last_error.find("TSDF blocks"), std::string::npos) << s.last_error;
  EXPECT_EQ(server_->num_open_sessions(), 0u);  // refused, not loaded
}

// A window that finds the server's work queue for the session full (one
// place, taken by keyframe 4 while the map job of the previous window is
// held) is refused for now, named by its reference; the client writes it
// again after max(retry_after_s, 0.05 s) (again while the queue stays
// full) and its reference is fused. Without the resend it would end
// CODE_SKIPPED ("the stream ended before ...").
TEST_F(MappingClientTest, AWindowRefusedForAFullQueueIsResentAndFused) {
  service::testing::MapJobGate gate;
  configure_ = [&gate](service::ServerOptions* o) {
    o->scheduler.max_ordered_per_lane = 1;
    o->map.mesh_interval_s = 0;  // no housekeeping flush jobs in the queue
    o->map.depth_observer = gate.Observer();
  };
  StartServer();
  EventLog log;
  auto client = OpenAndStart(MakeClient(), &log);
  ASSERT_TRUE(client);
  auto window = [](std::vector<size_t> indices) {
    std::vector<WindowMemberPose> w;
    for (size_t i : indices) w.push_back({i + 1, seq_->poses[i], 0, 0});
    return w;
  };
  for (size_t i = 0; i < 3; ++i) client->AddKeyframe(Upload(i));
  // All three stored first (else keyframe 3 could hold the queue's place
  // when this window comes).
  WaitUntil([&] { return client->stats().keyframes_acknowledged >= 3; }, 30, /*poll_ms=*/5);
  ASSERT_EQ(client->stats().keyframes_acknowledged, 3u);
  client->UpdateWindow(window({0, 1}));  // reference 1: its map job is held
  ASSERT_TRUE(gate.WaitHeld(30));
  // Keyframes go before windows, so keyframe 4 takes the queue's place.
  client->AddKeyframe(Upload(3));
  client->UpdateWindow(window({1, 2}));  // reference 2
  std::chrono::steady_clock::time_point refused_at;
  ClientEvent refused;
  {
    std::unique_lock<std::mutex> lock(log.mutex);
    ASSERT_TRUE(log.cv.wait_for(lock, std::chrono::seconds(30), [&] {
      for (const auto& [e, t] : log.events) {
        if (e.kind != ClientEvent::Kind::kWindowRetry) continue;
        refused = e;
        refused_at = t;
        return true;
      }
      return false;
    }));
  }
  gate.Open();
  EXPECT_EQ(refused.keyframe_id, 2u);
  EXPECT_GT(refused.retry_after_s, 0.0);
  EXPECT_DOUBLE_EQ(refused.delay_s, std::max(refused.retry_after_s, 0.05));
  EXPECT_NE(refused.message.find("work queue is full"), std::string::npos) << refused.message;
  ASSERT_TRUE(client->Finish(60).ok()) << client->stats().last_error;
  const ClientStats s = client->stats();
  // Refused again while the held job still meshes (each time resent after
  // the wait); every refusal named reference 2.
  EXPECT_GE(s.window_refusals, 1u);
  EXPECT_EQ(s.windows_retried, s.window_refusals);
  const auto window_retries = log.Of(ClientEvent::Kind::kWindowRetry);
  EXPECT_EQ(window_retries.size(), s.window_refusals);
  for (const auto& [e, t] : window_retries) EXPECT_EQ(e.keyframe_id, 2u) << e.message;
  EXPECT_EQ(s.errors, 0u) << s.last_error;
  EXPECT_EQ(s.keyframes_acknowledged, 4u);
  // Fused after the resend, which waited for the delay.
  const auto fused_at = gate.FusedAt(2);
  ASSERT_TRUE(fused_at.has_value());
  EXPECT_GE(std::chrono::duration<double>(*fused_at - refused_at).count(), refused.delay_s - 0.01);
  const auto states = KeyframeStates(port_, client->credentials());
  ASSERT_TRUE(states.count(2));
  EXPECT_EQ(states.at(2), v1::KeyframeStatus::CODE_FUSED);
  EXPECT_EQ(Describe(client->credentials()).keyframes_fused(), 2u);
}

// A refusal that waiting cannot fix (bad input: here a timestamp that is
// not finite) is reported once, the keyframe is not resent and later
// keyframes and windows (which leave it out) go on.
TEST_F(MappingClientTest, RejectedKeyframeIsReportedOnceAndNotResent) {
  StartServer();
  EventLog log;
  auto client = OpenAndStart(MakeClient(), &log);
  ASSERT_TRUE(client);
  for (size_t i = 0; i < 5; ++i) {
    if (i != 2) {
      Feed(client.get(), i);
      continue;
    }
    KeyframeUpload kf;
    kf.id = 3;
    kf.timestamp = std::nan("");
    kf.image = std::make_shared<const ImageRgb>(seq_->frames[i].rgb);
    kf.T_world_cam = seq_->poses[i];
    client->AddKeyframe(kf);
    std::vector<WindowMemberPose> w;
    for (size_t k = 0; k <= i; ++k) w.push_back({k + 1, seq_->poses[k], 0, 0});
    client->UpdateWindow(w);
  }
  ASSERT_TRUE(client->Finish(60).ok()) << client->stats().last_error;
  const ClientStats s = client->stats();
  EXPECT_EQ(s.keyframes_rejected, 1u);
  EXPECT_EQ(s.keyframes_acknowledged, 4u);
  EXPECT_EQ(s.keyframes_written, 5u);  // keyframe 3 once, never again
  EXPECT_EQ(s.keyframe_refusals, 0u);
  EXPECT_EQ(s.errors, 0u) << s.last_error;  // no window named keyframe 3
  const auto rejected = log.Of(ClientEvent::Kind::kKeyframeRejected);
  ASSERT_EQ(rejected.size(), 1u);
  EXPECT_EQ(rejected[0].first.keyframe_id, 3u);
  EXPECT_NE(rejected[0].first.message.find("timestamp"), std::string::npos) << rejected[0].first.message;
  std::vector<uint64_t> held;
  KeyframeStates(port_, client->credentials(), &held);
  EXPECT_EQ(held, (std::vector<uint64_t>{1, 2, 4, 5}));
}

// A new map (the VO reset: an unrelated world frame) goes to a new session;
// the first session is finished, saved and keeps exactly its own keyframes
// and map.
TEST_F(MappingClientTest, StartNewSessionKeepsTheSecondMapApartFromTheFirst) {
  StartServer();
  EventLog log;
  auto client = OpenAndStart(MakeClient(), &log);
  ASSERT_TRUE(client);
  for (size_t i = 0; i < 5; ++i) Feed(client.get(), i);
  client->StartNewSession();
  client->StartNewSession();  // nothing added since: ignored
  // The second map: keyframes 6..10 in a frame 3 m away (as unrelated as a
  // re-initialised VO's), windows of its own keyframes only.
  const SE3 T_new_old(Mat3::Identity(), Vec3(3, 0, 0));
  for (size_t i = 5; i < 10; ++i) {
    KeyframeUpload kf;
    kf.id = i + 1;
    kf.timestamp = double(i);
    kf.image = std::make_shared<const ImageRgb>(seq_->frames[i].rgb);
    kf.sensor_depth = std::make_shared<const DepthMap>(seq_->frames[i].depth);
    kf.T_world_cam = T_new_old * seq_->poses[i];
    client->AddKeyframe(kf);
    std::vector<WindowMemberPose> w;
    for (size_t k = 5; k <= i; ++k) w.push_back({k + 1, T_new_old * seq_->poses[k], 0, 0});
    client->UpdateWindow(w);
  }
  // The first session as it was when the switch happened.
  {
    std::unique_lock<std::mutex> lock(log.mutex);
    ASSERT_TRUE(log.cv.wait_for(lock, std::chrono::seconds(60), [&] {
      for (const auto& e : log.events) {
        if (e.first.kind == ClientEvent::Kind::kSessionStarted) return true;
      }
      return false;
    }));
  }
  const std::vector<SessionCredentials> sessions = client->sessions();
  ASSERT_EQ(sessions.size(), 2u);
  const v1::SessionInfo first_at_switch = Describe(sessions[0]);
  ASSERT_TRUE(client->Finish(60).ok()) << client->stats().last_error;
  const ClientStats s = client->stats();
  EXPECT_EQ(s.sessions, 2u);
  EXPECT_EQ(s.keyframes_acknowledged, 10u);
  EXPECT_EQ(s.keyframes_with_final_status, 10u);
  EXPECT_EQ(s.errors, 0u) << s.last_error;
  EXPECT_NE(sessions[0].session_id, sessions[1].session_id);
  EXPECT_EQ(client->credentials().session_id, sessions[1].session_id);
  // Saved when it ended; named apart.
  const auto saved = log.Of(ClientEvent::Kind::kSessionSaved);
  ASSERT_EQ(saved.size(), 1u);
  EXPECT_EQ(saved[0].first.session.session_id, sessions[0].session_id);
  EXPECT_TRUE(std::filesystem::exists(saved[0].first.message)) << saved[0].first.message;
  const v1::SessionInfo first = Describe(sessions[0]);
  const v1::SessionInfo second = Describe(sessions[1]);
  EXPECT_EQ(first.client_name(), "tandem_client");
  EXPECT_EQ(second.client_name(), "tandem_client-2");
  // Each map holds its own keyframes only; the first did not change after
  // the switch (no block, no mesh generation).
  std::vector<uint64_t> held_first, held_second;
  const auto states_first = KeyframeStates(port_, sessions[0], &held_first);
  const auto states_second = KeyframeStates(port_, sessions[1], &held_second);
  EXPECT_EQ(held_first, (std::vector<uint64_t>{1, 2, 3, 4, 5}));
  EXPECT_EQ(held_second, (std::vector<uint64_t>{6, 7, 8, 9, 10}));
  EXPECT_EQ(states_first.size(), 5u);
  EXPECT_EQ(states_second.size(), 5u);
  EXPECT_EQ(first.keyframes(), 5u);
  EXPECT_EQ(first.blocks(), first_at_switch.blocks());
  EXPECT_EQ(first.mesh_generation(), first_at_switch.mesh_generation());
  EXPECT_EQ(first.keyframes_fused(), first_at_switch.keyframes_fused());
  EXPECT_GT(first.blocks(), 0u);
  EXPECT_GT(second.blocks(), 0u);
}

// Saves the session (SaveSession) and reads which of its keyframes the
// server has marginalised (keyframes.txt of the save: id ... marginalized
// in the 13th column).
std::map<uint64_t, bool> SavedMarginalized(int port, const SessionCredentials& c) {
  grpc::ClientContext ctx;
  service::testing::SetToken(&ctx, c.token);
  v1::SessionRef ref;
  ref.set_session_id(c.session_id);
  v1::SaveSessionResponse resp;
  const grpc::Status st = service::testing::Connect(port)->SaveSession(&ctx, ref, &resp);
  EXPECT_TRUE(st.ok()) << st.error_message();
  std::map<uint64_t, bool> out;
  auto text = ReadFile(resp.saved_path() + "/keyframes.txt");
  EXPECT_TRUE(text.ok()) << text.status().ToString();
  if (!text.ok()) return out;
  std::istringstream in(*text);
  std::string line;
  while (std::getline(in, line)) {
    std::istringstream ls(line);
    std::vector<std::string> f;
    for (std::string w; ls >> w;) f.push_back(w);
    if (f.size() < 13) continue;
    out[std::stoull(f[0])] = f[12] == "1";
  }
  return out;
}

// The server acknowledges no marginalisation notice, so one can be lost
// with the server: here it was applied after the server's last save, and
// the server came back from that save (as after a crash). The resumed
// client writes the session's notices again: the keyframes end marginalised.
TEST_F(MappingClientTest, MarginalisationNoticesLostWithTheServerAreWrittenAgainOnResume) {
  StartServer();
  const int port = port_;
  EventLog log;
  auto client = OpenAndStart(MakeClient(), &log);
  ASSERT_TRUE(client);
  for (size_t i = 0; i < 4; ++i) {
    client->AddKeyframe(Upload(i));
    std::vector<WindowMemberPose> w;
    for (size_t k = 0; k <= i; ++k) w.push_back({k + 1, seq_->poses[k], 0, 0});
    client->UpdateWindow(w);
  }
  WaitUntil([&] { return client->stats().keyframes_acknowledged >= 4; }, 20);
  ASSERT_EQ(client->stats().keyframes_acknowledged, 4u);
  const SessionCredentials c = client->credentials();
  // The last save before the "crash": nothing marginalised yet.
  for (const auto& [id, marginalized] : SavedMarginalized(port, c)) EXPECT_FALSE(marginalized) << "keyframe " << id;
  const std::string dir = store_ + "/" + c.session_id, kept = store_ + "-kept";
  std::filesystem::copy(dir, kept, std::filesystem::copy_options::recursive);
  // Keyframes 1 and 2 leave the window; the server applies the notice.
  client->Marginalize({1, 2});
  std::map<uint64_t, bool> applied;
  for (int i = 0; i < 100 && !(applied[1] && applied[2]); ++i) {
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
    applied = SavedMarginalized(port, c);
  }
  ASSERT_TRUE(applied[1] && applied[2]);
  // The server goes away and comes back from the save before the notice.
  server_->Shutdown();
  server_.reset();
  (void)tandem::RemoveTree(dir);
  std::filesystem::rename(kept, dir);
  StartServer("127.0.0.1:" + std::to_string(port));
  ASSERT_TRUE(client->Finish(60).ok()) << client->stats().last_error;
  const ClientStats s = client->stats();
  EXPECT_GE(s.reconnects, 1u);
  EXPECT_EQ(s.marginalized_resent, 2u);
  EXPECT_EQ(s.errors, 0u) << s.last_error;
  const std::map<uint64_t, bool> after = SavedMarginalized(port, client->credentials());
  EXPECT_EQ(after, (std::map<uint64_t, bool>{{1, true}, {2, true}, {3, false}, {4, false}}));
}

TEST_F(MappingClientTest, ViewersTakeTheMeshLatticeFromTheServer) {
  // A server whose lattice is not the default voxel / 256 (nor a divisor of
  // it, so the old assumption would snap vertices to wrong lattice points).
  steps_per_voxel_ = 100;
  StartServer();
  auto client = MakeClient();
  ASSERT_TRUE(client);
  ASSERT_TRUE(client->Open().ok());
  client->Start();
  for (size_t i = 0; i < 4; ++i) Feed(client.get(), i);
  ASSERT_TRUE(client->Finish(60).ok()) << client->stats().last_error;
  const SessionCredentials c = client->credentials();
  const v1::SessionInfo info = Describe(c);
  const double voxel = double(info.map().voxel_size());
  EXPECT_DOUBLE_EQ(info.mesh_lattice_step(), voxel / 100);

  MeshAssembler assembler;
  GrpcFollowerOptions fo;
  fo.server_address = "127.0.0.1:" + std::to_string(port_);
  fo.session_id = c.session_id;
  fo.token = c.viewer_token;
  auto follower = GrpcMeshFollower::Create(fo, &assembler);
  ASSERT_TRUE(follower.ok()) << follower.status().ToString();
  (*follower)->Start();
  ASSERT_TRUE((*follower)->WaitForSnapshot(20));
  (*follower)->Stop();
  EXPECT_DOUBLE_EQ((*follower)->lattice_step(), voxel / 100);
  ASSERT_GT(assembler.num_blocks(), 10u);

  // The assembled mesh has exactly the vertices of the downloaded one; the
  // old assumption (voxel / 256) moves them off the server's lattice.
  grpc::ClientContext ctx;
  service::testing::SetToken(&ctx, c.viewer_token);
  v1::DownloadMeshRequest req;
  req.set_session_id(c.session_id);
  req.set_format(v1::DownloadMeshRequest::FORMAT_DRACO);
  v1::MeshFile file;
  ASSERT_TRUE(service::testing::Connect(port_)->DownloadMesh(&ctx, req, &file).ok());
  EXPECT_DOUBLE_EQ(file.lattice_step(), voxel / 100);
  mesh::MeshCodecOptions codec;
  codec.step = file.lattice_step();
  auto downloaded = mesh::DecodeMesh(file.data(), codec);
  ASSERT_TRUE(downloaded.ok());
  auto vertices = [](const TriangleMesh& m) {
    std::set<std::tuple<float, float, float>> v;
    for (const auto& p : m.vertices) v.insert({p.x(), p.y(), p.z()});
    return v;
  };
  auto joined = assembler.BuildMesh((*follower)->lattice_step());
  ASSERT_TRUE(joined.ok());
  const auto want = vertices(*downloaded);
  EXPECT_TRUE(vertices(*joined) == want) << vertices(*joined).size() << " vs " << want.size() << " vertices";
  auto assumed = assembler.BuildMesh(voxel / mesh::kDefaultStepsPerVoxel);
  ASSERT_TRUE(assumed.ok());
  size_t moved = 0;
  for (const auto& v : vertices(*assumed)) moved += want.count(v) == 0;
  EXPECT_GT(moved, want.size() / 2) << "of " << want.size() << " vertices";
}

}  // namespace
}  // namespace tandem::net
