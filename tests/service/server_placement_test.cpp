// Session placement and the GPU memory limit of the mapping server on
// loopback (placement.h): the device each session reports, the server's
// config checks, RESOURCE_EXHAUSTED from the limit, and (with two or more
// GPUs) sessions spread over devices. GPU tests skip without a GPU and say
// why; the placement policy itself is tested in placement_test.cpp.
#include <chrono>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <set>
#include <thread>

#include <gtest/gtest.h>

#include "service_test_utils.h"
#include "tandem/common/io.h"
#include "tandem/service/map_backend.h"
#include "tandem/service/mapping_server.h"
#include "tandem/service/mvs_depth_source.h"
#include "tandem/service/placement.h"
#include "test_utils.h"

namespace tandem::service {
namespace {

using namespace testing;
using Code = v1::KeyframeStatus::Code;

// Sessions with sensor depth (the default) put only their TSDF map on a GPU:
// that needs the CUDA map in this build and a device.
int MapGpus() { return CudaMapAvailable() ? VisibleGpuCount() : 0; }

class ServerPlacementTest : public ::testing::Test {
 protected:
  Status StartServer(ServerOptions o) {
    o.store_dir = tandem::testing::MakeTempDir("server_placement_test");
    stores_.push_back(o.store_dir);
    o.log_events = true;  // the placement lines are part of what this shows
    server_ = std::make_unique<MappingServer>(o);
    Status st = server_->Start("127.0.0.1:0");
    if (st.ok()) stub_ = Connect(server_->port());
    return st;
  }
  void TearDown() override {
    server_.reset();
    for (const std::string& d : stores_) (void)tandem::RemoveTree(d);
  }
  grpc::Status Open(const PinholeCamera& K, uint32_t max_blocks, v1::OpenSessionResponse* resp) {
    grpc::ClientContext ctx;
    v1::OpenSessionRequest req;
    req.set_client_name("placement");
    *req.mutable_camera() = CameraProto(K);
    req.mutable_map()->set_max_blocks(max_blocks);
    req.set_protocol_version(1);
    return stub_->OpenSession(&ctx, req, resp);
  }
  v1::SessionInfo Describe(const v1::OpenSessionResponse& s) {
    return DescribeSession(stub_.get(), s.session_id(), s.viewer_token());
  }
  grpc::Status Close(const v1::OpenSessionResponse& s) { return CloseSession(stub_.get(), s.session_id(), s.token()); }
  // Sessions on the GPUs, summed.
  int PlacedSessions() const {
    int n = 0;
    for (const GpuLoad& g : server_->gpu_loads()) n += g.sessions;
    return n;
  }

  std::unique_ptr<MappingServer> server_;
  std::unique_ptr<v1::Mapping::Stub> stub_;
  std::vector<std::string> stores_;
};

TEST_F(ServerPlacementTest, SessionsReportTheDeviceTheyRunOn) {
  ASSERT_TRUE(StartServer({}).ok());
  const Sequence seq = MakeSequence(5, 3);
  v1::OpenSessionResponse a, b;
  ASSERT_TRUE(Open(seq.camera, 0, &a).ok());
  ASSERT_TRUE(Open(seq.camera, 0, &b).ok());
  const std::string da = Describe(a).device(), db = Describe(b).device();
  if (MapGpus() == 0) {
    std::cout << "no GPU for the CUDA map here (CudaMapAvailable " << std::boolalpha << CudaMapAvailable() << ", "
              << VisibleGpuCount() << " CUDA devices): sessions run on the CPU\n";
    EXPECT_EQ(da, "cpu");
    EXPECT_EQ(db, "cpu");
    EXPECT_TRUE(server_->gpu_loads().empty());
  } else {
    EXPECT_EQ(da.rfind("cuda:", 0), 0u) << da;
    EXPECT_EQ(db.rfind("cuda:", 0), 0u) << db;
  }
  EXPECT_NE(server_->pipeline_description().find(MapGpus() == 0 ? "sessions run on the CPU" : "least loaded"),
            std::string::npos)
      << server_->pipeline_description();

  // ListSessions shows the same; a saved session has no device until it is loaded.
  ASSERT_TRUE(RunTrack(stub_.get(), a.session_id(), a.token(), SessionMessages(seq)).status.ok());
  ASSERT_TRUE(Close(a).ok());
  {
    grpc::ClientContext ctx;
    v1::ListSessionsResponse list;
    ASSERT_TRUE(stub_->ListSessions(&ctx, {}, &list).ok());
    ASSERT_EQ(list.sessions_size(), 2);
    for (const v1::SessionInfo& info : list.sessions()) {
      if (info.session_id() == a.session_id()) {
        EXPECT_EQ(info.state(), v1::SessionInfo::STATE_SAVED);
        EXPECT_EQ(info.device(), "");
      } else {
        EXPECT_EQ(info.device(), db);
      }
    }
  }
  v1::OpenSessionResponse loaded;
  {
    grpc::ClientContext ctx;
    SetToken(&ctx, a.token());
    v1::LoadSessionRequest req;
    req.set_session_id(a.session_id());
    ASSERT_TRUE(stub_->LoadSession(&ctx, req, &loaded).ok());
  }
  const std::string dl = Describe(loaded).device();
  if (MapGpus() == 0) {
    EXPECT_EQ(dl, "cpu");
  } else {
    EXPECT_EQ(dl.rfind("cuda:", 0), 0u) << dl;
  }
}

TEST_F(ServerPlacementTest, ConfigErrorsNameTheField) {
  ServerOptions o;
  o.gpus = {-1};
  Status st = StartServer(o);
  EXPECT_EQ(st.code(), StatusCode::kInvalidArgument);
  EXPECT_NE(st.message().find("gpus"), std::string::npos) << st.message();

  o.gpus = {0, 0};
  st = StartServer(o);
  EXPECT_EQ(st.code(), StatusCode::kInvalidArgument);
  EXPECT_NE(st.message().find("listed twice"), std::string::npos) << st.message();

  o.gpus = {};
  o.gpu_memory_limit_mib = 1024;
  o.session.max_blocks = 0;
  st = StartServer(o);
  EXPECT_EQ(st.code(), StatusCode::kInvalidArgument);
  EXPECT_NE(st.message().find("gpu_memory_limit_mib needs session.max_blocks > 0"), std::string::npos)
      << st.message();
}

TEST_F(ServerPlacementTest, CpuSessionsAreNotBoundByTheGpuLimit) {
  if (MapGpus() > 0) GTEST_SKIP() << "this machine has a GPU for the CUDA map; GpuMemoryLimit* cover it";
  ServerOptions o;
  o.gpus = {0, 1};            // no GPU here: ignored, and logged
  o.gpu_memory_limit_mib = 1;  // would refuse any GPU session
  ASSERT_TRUE(StartServer(o).ok());
  EXPECT_NE(server_->pipeline_description().find("gpu_memory_limit_mib does not apply"), std::string::npos)
      << server_->pipeline_description();
  EXPECT_NE(server_->pipeline_description().find("gpus [0, 1] ignored"), std::string::npos)
      << server_->pipeline_description();
  const Sequence seq = MakeSequence(6, 2);
  v1::OpenSessionResponse s;
  const grpc::Status st = Open(seq.camera, 0, &s);
  ASSERT_TRUE(st.ok()) << st.error_message();
  EXPECT_EQ(Describe(s).device(), "cpu");
}

TEST_F(ServerPlacementTest, GpuMemoryLimitGivesResourceExhaustedAndMapsKeepTheirBudget) {
  const int gpus = MapGpus();
  if (gpus == 0) {
    GTEST_SKIP() << "no GPU for the CUDA map (CudaMapAvailable " << CudaMapAvailable() << ", " << VisibleGpuCount()
                 << " CUDA devices): the GPU memory limit applies to GPU sessions only";
  }
  // 2000 blocks at 320x240: 2000 x 6272 B + 320 x 240 x 32 B + 32 MiB = 46.3 MiB
  // accounted per session, so one fits under 64 MiB per GPU, two do not.
  const Sequence seq = MakeSequence(7, 8);
  const uint64_t estimate = EstimateSessionGpuBytes(2000, seq.camera.width, seq.camera.height, true, 0, 0);
  ASSERT_LT(estimate, uint64_t(64) << 20);
  ASSERT_GT(2 * estimate, uint64_t(64) << 20);
  ServerOptions o;
  o.gpu_memory_limit_mib = 64;
  ASSERT_TRUE(StartServer(o).ok());
  std::vector<v1::OpenSessionResponse> sessions(static_cast<size_t>(gpus));
  std::set<std::string> devices;
  for (int i = 0; i < gpus; ++i) {
    const grpc::Status st = Open(seq.camera, 2000, &sessions[size_t(i)]);
    ASSERT_TRUE(st.ok()) << "session " << i << ": " << st.error_message();
    devices.insert(Describe(sessions[size_t(i)]).device());
  }
  EXPECT_EQ(devices.size(), size_t(gpus));  // one per GPU: the next fits nowhere
  v1::OpenSessionResponse refused;
  grpc::Status st = Open(seq.camera, 2000, &refused);
  EXPECT_EQ(st.error_code(), grpc::StatusCode::RESOURCE_EXHAUSTED) << st.error_message();
  std::cout << "refused: " << st.error_message() << "\n";
  EXPECT_NE(st.error_message().find("gpu_memory_limit_mib is 64 MiB per GPU"), std::string::npos)
      << st.error_message();
  EXPECT_NE(st.error_message().find("cuda:0 has"), std::string::npos) << st.error_message();

  // A map at its budget follows the budget policy (evict the farthest) on
  // its pre-allocated pool: every window fused, no errors, never more blocks.
  const TrackResult r =
      RunTrack(stub_.get(), sessions[0].session_id(), sessions[0].token(), SessionMessages(seq), /*paced=*/true);
  ASSERT_TRUE(r.status.ok()) << r.status.error_message();
  for (const auto& s : r.statuses) EXPECT_NE(s.code(), Code::KeyframeStatus_Code_CODE_ERROR) << s.message();
  const v1::SessionInfo info = Describe(sessions[0]);
  EXPECT_EQ(info.keyframes_fused(), seq.frames.size() - 1);
  EXPECT_LE(info.blocks(), 2000u);
  EXPECT_GT(info.blocks(), 0u);
  std::cout << info.blocks() << " blocks of a budget of 2000 after " << info.keyframes_fused() << " fusions\n";

  // Closing a session gives its room back by the time the close returns,
  // though its tracking client's stream is still open (it holds the
  // session object until it ends).
  grpc::ClientContext track_ctx;
  bool written = false;
  auto track = OpenTrack(stub_.get(), &track_ctx, sessions[0].session_id(), sessions[0].token(), &written);
  ASSERT_TRUE(written);
  ASSERT_TRUE(track->Write(KeyframeMessage(seq, 0, 1)));
  v1::ServerMessage answer;
  ASSERT_TRUE(track->Read(&answer));  // "already stored": the stream is attached to the session
  EXPECT_EQ(answer.status().error_code(), int(grpc::StatusCode::ALREADY_EXISTS)) << answer.status().message();
  ASSERT_TRUE(Close(sessions[0]).ok());
  EXPECT_EQ(PlacedSessions(), gpus - 1);
  v1::OpenSessionResponse again;
  st = Open(seq.camera, 2000, &again);
  EXPECT_TRUE(st.ok()) << st.error_message();
  track_ctx.TryCancel();
  (void)track->Finish();
}

TEST_F(ServerPlacementTest, TwoGpusTakeOneSessionEach) {
  const int gpus = MapGpus();
  if (gpus < 2) {
    GTEST_SKIP() << "needs 2 CUDA devices for the CUDA map; this machine has " << VisibleGpuCount()
                 << " (CudaMapAvailable " << CudaMapAvailable() << ")";
  }
  ASSERT_TRUE(StartServer({}).ok());
  const Sequence seq = MakeSequence(8, 6);
  v1::OpenSessionResponse a, b, c;
  ASSERT_TRUE(Open(seq.camera, 0, &a).ok());
  ASSERT_TRUE(Open(seq.camera, 0, &b).ok());
  EXPECT_EQ(Describe(a).device(), "cuda:0");
  EXPECT_EQ(Describe(b).device(), "cuda:1");
  // Both GPUs work at once and fuse alike.
  TrackResult ra, rb;
  std::thread ta([&] { ra = RunTrack(stub_.get(), a.session_id(), a.token(), SessionMessages(seq), true); });
  std::thread tb([&] { rb = RunTrack(stub_.get(), b.session_id(), b.token(), SessionMessages(seq), true); });
  ta.join();
  tb.join();
  ASSERT_TRUE(ra.status.ok()) << ra.status.error_message();
  ASSERT_TRUE(rb.status.ok()) << rb.status.error_message();
  EXPECT_EQ(Describe(a).keyframes_fused(), seq.frames.size() - 1);
  EXPECT_EQ(Describe(b).keyframes_fused(), seq.frames.size() - 1);
  EXPECT_EQ(Describe(a).blocks(), Describe(b).blocks());  // the same input on two devices
  // A third session: 1 each, equal bytes: the lowest index (or a third GPU).
  ASSERT_TRUE(Open(seq.camera, 0, &c).ok());
  EXPECT_EQ(Describe(c).device(), gpus > 2 ? "cuda:2" : "cuda:0");

  // gpus: [1] puts every session on device 1.
  ServerOptions only1;
  only1.gpus = {1};
  ASSERT_TRUE(StartServer(only1).ok());
  v1::OpenSessionResponse d;
  ASSERT_TRUE(Open(seq.camera, 0, &d).ok());
  EXPECT_EQ(Describe(d).device(), "cuda:1");
}

TEST_F(ServerPlacementTest, TwoGpusRunCvaMvsNetEach) {
  if (!CvaMvsNetAvailable()) GTEST_SKIP() << "this build has no LibTorch, so no CVA-MVSNet";
  if (ResolveMvsDevice("auto") == "cpu" || VisibleGpuCount() < 2) {
    GTEST_SKIP() << "needs a CUDA LibTorch and 2 CUDA devices; this machine has " << VisibleGpuCount()
                 << " (MVS auto device: " << ResolveMvsDevice("auto") << ")";
  }
  const std::string weights = DefaultMvsWeightsPath("cuda");
  if (!std::ifstream(weights).good()) GTEST_SKIP() << "no MVS weight file at " << weights;
  ServerOptions o;
  o.map.depth_source = DepthSourceKind::kCvaMvsNet;
  o.map.mvs.device = "cuda";  // one engine per GPU
  o.map.mvs.num_views = 3;
  o.map.mvs.fallback_mean_sparse_depth = 2.0;
  o.map.mvs.weights_path = weights;
  ASSERT_TRUE(StartServer(o).ok());
  std::cout << server_->pipeline_description() << "\n";
  const std::vector<GpuLoad> loads = server_->gpu_loads();
  ASSERT_GE(loads.size(), 2u);
  for (const GpuLoad& g : loads) std::cout << DeviceName(g.device) << ": " << (g.accounted_bytes >> 20) << " MiB\n";
  const Sequence seq = MakeSequence(9, 6);
  v1::OpenSessionResponse a, b;
  ASSERT_TRUE(Open(seq.camera, 0, &a).ok());
  ASSERT_TRUE(Open(seq.camera, 0, &b).ok());
  EXPECT_EQ(Describe(a).device(), "cuda:0");
  EXPECT_EQ(Describe(b).device(), "cuda:1");
  std::vector<v1::ClientMessage> messages = SessionMessages(seq);
  for (v1::ClientMessage& m : messages) {
    if (m.has_keyframe()) m.mutable_keyframe()->clear_sensor_depth();
  }
  TrackResult ra, rb;
  std::thread ta([&] { ra = RunTrack(stub_.get(), a.session_id(), a.token(), messages, true); });
  std::thread tb([&] { rb = RunTrack(stub_.get(), b.session_id(), b.token(), messages, true); });
  ta.join();
  tb.join();
  for (const TrackResult* r : {&ra, &rb}) {
    ASSERT_TRUE(r->status.ok()) << r->status.error_message();
    for (const auto& s : r->statuses) EXPECT_NE(s.code(), Code::KeyframeStatus_Code_CODE_ERROR) << s.message();
  }
  EXPECT_GT(Describe(a).keyframes_fused(), 0u);
  EXPECT_GT(Describe(b).keyframes_fused(), 0u);
}

}  // namespace
}  // namespace tandem::service
