// The mapping server on loopback: full sessions with sensor depth, several
// sessions at once, viewers, and every kind of bad input.
#include <algorithm>
#include <atomic>
#include <condition_variable>
#include <cstdio>
#include <map>
#include <filesystem>
#include <iostream>
#include <mutex>
#include <thread>

#include <gtest/gtest.h>

#include "service_test_utils.h"
#include "tandem/common/io.h"
#include "tandem/eval/mesh_metrics.h"
#include "tandem/service/image_codec.h"
#include "tandem/service/mapping_server.h"
#include "test_utils.h"

namespace tandem::service {
namespace {

using namespace testing;
using Code = v1::KeyframeStatus::Code;

class MappingServerTest : public ::testing::Test {
 protected:
  void StartServer(ServerOptions o = {}) {
    if (o.store_dir.empty()) o.store_dir = tandem::testing::MakeTempDir("mapping_server_test");
    stores_.push_back(o.store_dir);
    o.log_events = false;
    server_ = std::make_unique<MappingServer>(o);
    ASSERT_TRUE(server_->Start("127.0.0.1:0").ok());
    stub_ = Connect(server_->port());
  }
  void SetUp() override { StartServer(); }
  void TearDown() override {
    server_.reset();
    for (const std::string& d : stores_) (void)tandem::RemoveTree(d);
  }

  v1::OpenSessionResponse Open(const PinholeCamera& K, const std::string& name = "test") {
    grpc::ClientContext ctx;
    v1::OpenSessionRequest req;
    req.set_client_name(name);
    *req.mutable_camera() = CameraProto(K);
    req.set_protocol_version(1);
    v1::OpenSessionResponse resp;
    grpc::Status st = stub_->OpenSession(&ctx, req, &resp);
    EXPECT_TRUE(st.ok()) << st.error_message();
    EXPECT_EQ(resp.token().size(), 32u);
    return resp;
  }
  v1::SessionInfo Describe(const v1::OpenSessionResponse& s) {
    return DescribeSession(stub_.get(), s.session_id(), s.viewer_token());
  }

  std::unique_ptr<MappingServer> server_;
  std::unique_ptr<v1::Mapping::Stub> stub_;
  std::vector<std::string> stores_;
};

// Median |rendered - truth| over pixels valid in both, and the share of
// true pixels the rendering covers.
std::pair<double, double> DepthError(const v1::RenderedDepth& r, const DepthMap& truth) {
  auto raw = DecodePng16(r.depth().png16());
  EXPECT_TRUE(raw.ok());
  const DepthMap d = U16ToDepth(*raw, r.depth().scale());
  std::vector<float> err;
  size_t valid = 0;
  for (size_t p = 0; p < truth.size(); ++p) {
    if (!IsValidDepth(truth.data()[p])) continue;
    ++valid;
    if (IsValidDepth(d.data()[p])) err.push_back(std::abs(d.data()[p] - truth.data()[p]));
  }
  if (err.empty()) return {1e9, 0};
  std::nth_element(err.begin(), err.begin() + err.size() / 2, err.end());
  return {err[err.size() / 2], double(err.size()) / valid};
}

TEST_F(MappingServerTest, FullSessionWithSensorDepthGivesDepthAndMesh) {
  const Sequence seq = MakeSequence(11, 12);
  const v1::OpenSessionResponse s = Open(seq.camera);

  // A viewer that is there from the start follows the deltas.
  std::mutex vm;
  std::map<std::tuple<int, int, int>, std::string> viewer_blocks;
  std::atomic<uint64_t> viewer_generation{0};
  grpc::ClientContext viewer_ctx;
  SetToken(&viewer_ctx, s.viewer_token());
  v1::SubscribeMeshRequest sub;
  sub.set_session_id(s.session_id());
  auto viewer = stub_->SubscribeMesh(&viewer_ctx, sub);
  std::thread viewer_thread([&] {
    v1::MeshUpdate u;
    while (viewer->Read(&u)) {
      std::lock_guard<std::mutex> lock(vm);
      for (const auto& b : u.blocks()) {
        if (b.draco().empty()) {
          viewer_blocks.erase({b.index().x(), b.index().y(), b.index().z()});
        } else {
          viewer_blocks[{b.index().x(), b.index().y(), b.index().z()}] = b.draco();
        }
      }
      viewer_generation = u.generation();
    }
  });

  // Paced like a client slower than the server: every window is fused.
  const TrackResult r = RunTrack(stub_.get(), s.session_id(), s.token(), SessionMessages(seq), /*paced=*/true);
  ASSERT_TRUE(r.status.ok()) << r.status.error_message();
  size_t fused = 0, skipped = 0;
  for (uint64_t id = 1; id <= seq.frames.size(); ++id) {
    EXPECT_NE(r.Last(id, Code::KeyframeStatus_Code_CODE_RECEIVED), nullptr) << "keyframe " << id;
    if (r.Last(id, Code::KeyframeStatus_Code_CODE_FUSED)) ++fused;
    if (r.Last(id, Code::KeyframeStatus_Code_CODE_SKIPPED)) ++skipped;
  }
  for (const auto& st : r.statuses) EXPECT_NE(st.code(), Code::KeyframeStatus_Code_CODE_ERROR) << st.message();
  // Every keyframe but the newest is some window's reference; the newest is
  // reported skipped when the stream ends, so each has one final status.
  EXPECT_EQ(fused, seq.frames.size() - 1);
  EXPECT_EQ(skipped, 1u);
  const v1::KeyframeStatus* newest = r.Last(seq.frames.size(), Code::KeyframeStatus_Code_CODE_SKIPPED);
  ASSERT_NE(newest, nullptr);
  EXPECT_NE(newest->message().find("stream ended"), std::string::npos) << newest->message();
  EXPECT_EQ(r.depths.size(), seq.frames.size());
  ASSERT_FALSE(r.depths.empty());
  EXPECT_EQ(r.depths.back().keyframe_id(), seq.frames.size());

  // Rendered depth at the newest keyframe matches the renderer's depth.
  const auto [median, coverage] = DepthError(r.depths.back(), seq.frames.back().depth);
  std::cout << fused << " keyframes fused, " << skipped << " skipped; rendered depth at keyframe "
            << r.depths.back().keyframe_id() << ": median error " << median * 1000 << " mm, coverage "
            << coverage * 100 << " %\n";
  EXPECT_LT(median, 0.01);
  EXPECT_GT(coverage, 0.5);

  v1::SessionInfo info = Describe(s);
  for (int i = 0; i < 100 && info.state() != v1::SessionInfo::STATE_IDLE; ++i) {  // the server sees the end a bit later
    std::this_thread::sleep_for(std::chrono::milliseconds(10));
    info = Describe(s);
  }
  EXPECT_EQ(info.keyframes(), seq.frames.size());
  EXPECT_EQ(info.keyframes_fused(), fused);
  EXPECT_EQ(info.state(), v1::SessionInfo::STATE_IDLE);

  // A viewer that joins late gets the whole mesh, and it is accurate.
  const Snapshot late = TakeSnapshot(stub_.get(), s.session_id(), s.viewer_token());
  ASSERT_TRUE(late.status.ok()) << late.status.error_message();
  EXPECT_EQ(late.generation, info.mesh_generation());
  const TriangleMesh mesh = DecodeSnapshot(late, 0.01);
  size_t bytes = 0;
  for (const auto& [i, b] : late.blocks) bytes += b.size();
  ASSERT_GT(mesh.triangles.size(), 10000u);
  // Completion over the surfaces the keyframes saw (as the TSDF tests do).
  std::vector<eval::DepthView> views;
  for (size_t i = 0; i < seq.frames.size(); ++i) views.push_back({seq.camera, seq.poses[i], seq.frames[i].depth});
  auto m = eval::EvaluateMesh(seq.scene->mesh(), mesh, {}, &views);
  ASSERT_TRUE(m.ok()) << m.status().ToString();
  std::cout << "mesh: " << late.blocks.size() << " blocks in " << late.messages << " messages, " << mesh.triangles.size()
            << " triangles, " << double(bytes) / mesh.triangles.size() << " Draco bytes/triangle; accuracy "
            << m->accuracy_m * 1000 << " mm, completion " << m->completion_m * 1000 << " mm, completion ratio "
            << m->completion_ratio * 100 << " %, precision ratio " << m->precision_ratio * 100 << " %\n";
  EXPECT_LT(m->accuracy_m, 0.01);
  EXPECT_GT(m->precision_ratio, 0.95);
  EXPECT_GT(late.messages, 1u);  // batched

  // The early viewer, once caught up, holds exactly the same blocks.
  for (int i = 0; i < 200 && viewer_generation.load() < info.mesh_generation(); ++i) {
    std::this_thread::sleep_for(std::chrono::milliseconds(25));
  }
  viewer_ctx.TryCancel();
  viewer_thread.join();
  (void)viewer->Finish();
  {
    std::lock_guard<std::mutex> lock(vm);
    EXPECT_EQ(viewer_generation.load(), info.mesh_generation());
    EXPECT_TRUE(viewer_blocks == late.blocks) << viewer_blocks.size() << " vs " << late.blocks.size() << " blocks";
  }

  // Downloads.
  for (auto format : {v1::DownloadMeshRequest::FORMAT_PLY, v1::DownloadMeshRequest::FORMAT_OBJ,
                      v1::DownloadMeshRequest::FORMAT_DRACO}) {
    grpc::ClientContext ctx;
    SetToken(&ctx, s.viewer_token());
    v1::DownloadMeshRequest req;
    req.set_session_id(s.session_id());
    req.set_format(format);
    v1::MeshFile file;
    grpc::Status st = stub_->DownloadMesh(&ctx, req, &file);
    ASSERT_TRUE(st.ok()) << st.error_message();
    EXPECT_GT(file.data().size(), 1000u);
    EXPECT_NEAR(double(file.triangles()), double(mesh.triangles.size()), 0.01 * mesh.triangles.size());
  }
}

TEST_F(MappingServerTest, ThreeSessionsAtOnce) {
  std::vector<Sequence> seqs;
  for (uint64_t seed : {21u, 22u, 23u}) seqs.push_back(MakeSequence(seed, 6));
  std::vector<v1::OpenSessionResponse> sessions;
  for (const auto& q : seqs) sessions.push_back(Open(q.camera));
  std::vector<TrackResult> results(3);
  std::vector<std::thread> clients;
  for (size_t k = 0; k < 3; ++k) {
    clients.emplace_back([&, k] {
      results[k] = RunTrack(stub_.get(), sessions[k].session_id(), sessions[k].token(), SessionMessages(seqs[k]));
    });
  }
  for (auto& t : clients) t.join();
  std::set<uint64_t> block_counts;
  for (size_t k = 0; k < 3; ++k) {
    ASSERT_TRUE(results[k].status.ok()) << results[k].status.error_message();
    ASSERT_FALSE(results[k].depths.empty());
    const auto [median, coverage] = DepthError(results[k].depths.back(), seqs[k].frames.back().depth);
    EXPECT_LT(median, 0.01) << "session " << k;
    const v1::SessionInfo info = Describe(sessions[k]);
    EXPECT_EQ(info.keyframes(), 6u);
    // At full speed newer windows replace queued ones: each reference
    // keyframe is fused or skipped, and the newest window always runs.
    size_t fused = 0, skipped = 0;
    for (uint64_t id = 1; id <= 5; ++id) {
      fused += results[k].Last(id, Code::KeyframeStatus_Code_CODE_FUSED) != nullptr;
      skipped += results[k].Last(id, Code::KeyframeStatus_Code_CODE_SKIPPED) != nullptr;
    }
    EXPECT_GE(fused + skipped, 5u);
    EXPECT_GE(fused, 1u);
    EXPECT_NE(results[k].Last(5, Code::KeyframeStatus_Code_CODE_FUSED), nullptr);
    EXPECT_EQ(info.keyframes_fused(), fused);
    block_counts.insert(info.blocks());
  }
  EXPECT_EQ(block_counts.size(), 3u);  // three different maps
  grpc::ClientContext ctx;
  v1::ListSessionsResponse list;
  ASSERT_TRUE(stub_->ListSessions(&ctx, {}, &list).ok());
  EXPECT_EQ(list.sessions_size(), 3);
  for (const auto& info : list.sessions()) EXPECT_EQ(info.keyframes(), 6u);
}

TEST_F(MappingServerTest, SessionCallsCheckTokensAndIds) {
  const Sequence seq = MakeSequence(31, 2);
  const v1::OpenSessionResponse s = Open(seq.camera);
  EXPECT_NE(s.token(), s.viewer_token());
  auto describe = [&](const std::string& id, const std::string& token) {
    grpc::ClientContext ctx;
    if (!token.empty()) SetToken(&ctx, token);
    v1::SessionRef ref;
    ref.set_session_id(id);
    v1::SessionInfo info;
    return stub_->DescribeSession(&ctx, ref, &info).error_code();
  };
  EXPECT_EQ(describe(s.session_id(), ""), grpc::StatusCode::UNAUTHENTICATED);
  EXPECT_EQ(describe(s.session_id(), "0123"), grpc::StatusCode::PERMISSION_DENIED);
  EXPECT_EQ(describe("feedfeedfeedfeed", s.token()), grpc::StatusCode::NOT_FOUND);
  EXPECT_EQ(describe(s.session_id(), s.viewer_token()), grpc::StatusCode::OK);
  {  // The viewer token is read-only.
    grpc::ClientContext ctx;
    SetToken(&ctx, s.viewer_token());
    v1::SessionRef ref;
    ref.set_session_id(s.session_id());
    v1::SaveSessionResponse resp;
    EXPECT_EQ(stub_->SaveSession(&ctx, ref, &resp).error_code(), grpc::StatusCode::PERMISSION_DENIED);
    const TrackResult r = RunTrack(stub_.get(), s.session_id(), s.viewer_token(), {});
    EXPECT_EQ(r.status.error_code(), grpc::StatusCode::PERMISSION_DENIED);
  }
  // Bad OpenSession requests.
  auto open = [&](v1::OpenSessionRequest req) {
    grpc::ClientContext ctx;
    v1::OpenSessionResponse resp;
    return stub_->OpenSession(&ctx, req, &resp);
  };
  v1::OpenSessionRequest bad;
  *bad.mutable_camera() = CameraProto(seq.camera);
  bad.mutable_camera()->set_fx(0);
  EXPECT_EQ(open(bad).error_code(), grpc::StatusCode::INVALID_ARGUMENT);
  *bad.mutable_camera() = CameraProto(seq.camera);
  bad.mutable_camera()->set_cx(std::nan(""));
  EXPECT_EQ(open(bad).error_code(), grpc::StatusCode::INVALID_ARGUMENT);
  *bad.mutable_camera() = CameraProto(seq.camera);
  bad.mutable_map()->set_voxel_size(-1);
  EXPECT_EQ(open(bad).error_code(), grpc::StatusCode::INVALID_ARGUMENT);
  bad.mutable_map()->set_voxel_size(0);
  bad.set_protocol_version(2);
  grpc::Status newer = open(bad);
  EXPECT_EQ(newer.error_code(), grpc::StatusCode::FAILED_PRECONDITION);
  EXPECT_NE(newer.error_message().find("protocol version"), std::string::npos);

  // A closed session: saved -> FAILED_PRECONDITION (load it first); discarded -> NOT_FOUND.
  {
    v1::CloseSessionResponse resp;
    ASSERT_TRUE(CloseSession(stub_.get(), s.session_id(), s.token(), /*discard=*/false, &resp).ok());
    EXPECT_FALSE(resp.saved_path().empty());
  }
  EXPECT_EQ(RunTrack(stub_.get(), s.session_id(), s.token(), {}).status.error_code(),
            grpc::StatusCode::FAILED_PRECONDITION);
  const v1::OpenSessionResponse s2 = Open(seq.camera);
  {
    v1::CloseSessionResponse resp;
    ASSERT_TRUE(CloseSession(stub_.get(), s2.session_id(), s2.token(), /*discard=*/true, &resp).ok());
    EXPECT_TRUE(resp.saved_path().empty());
  }
  EXPECT_EQ(RunTrack(stub_.get(), s2.session_id(), s2.token(), {}).status.error_code(), grpc::StatusCode::NOT_FOUND);
  // Loading needs the saved read-write token.
  {
    grpc::ClientContext ctx;
    SetToken(&ctx, s.viewer_token());
    v1::LoadSessionRequest req;
    req.set_session_id(s.session_id());
    v1::OpenSessionResponse resp;
    EXPECT_EQ(stub_->LoadSession(&ctx, req, &resp).error_code(), grpc::StatusCode::PERMISSION_DENIED);
  }
  {
    grpc::ClientContext ctx;
    SetToken(&ctx, s.token());
    v1::LoadSessionRequest req;
    req.set_session_id("../../etc");
    v1::OpenSessionResponse resp;
    EXPECT_EQ(stub_->LoadSession(&ctx, req, &resp).error_code(), grpc::StatusCode::INVALID_ARGUMENT);
  }
}

TEST_F(MappingServerTest, TrackStreamErrorsEndTheStream) {
  const Sequence seq = MakeSequence(41, 2);
  const v1::OpenSessionResponse s = Open(seq.camera);
  // No first message naming the session.
  EXPECT_EQ(RunTrack(stub_.get(), "", s.token(), {KeyframeMessage(seq, 0, 1)}).status.error_code(),
            grpc::StatusCode::FAILED_PRECONDITION);
  EXPECT_EQ(RunTrack(stub_.get(), "abcdefabcdefabcd", s.token(), {}).status.error_code(), grpc::StatusCode::NOT_FOUND);
  EXPECT_EQ(RunTrack(stub_.get(), s.session_id(), "", {}).status.error_code(), grpc::StatusCode::UNAUTHENTICATED);
  EXPECT_EQ(RunTrack(stub_.get(), s.session_id(), "nope", {}).status.error_code(), grpc::StatusCode::PERMISSION_DENIED);
  // None of that hurt the session.
  const TrackResult ok = RunTrack(stub_.get(), s.session_id(), s.token(), {KeyframeMessage(seq, 0, 1)});
  EXPECT_TRUE(ok.status.ok());
  EXPECT_NE(ok.Last(1, Code::KeyframeStatus_Code_CODE_RECEIVED), nullptr);
}

TEST_F(MappingServerTest, BadMessagesAreRejectedAndTheSessionGoesOn) {
  const Sequence seq = MakeSequence(51, 3);
  const v1::OpenSessionResponse s = Open(seq.camera);
  std::vector<v1::ClientMessage> msgs;
  std::vector<std::pair<uint64_t, grpc::StatusCode>> expected;
  auto add = [&](v1::ClientMessage m, uint64_t id, grpc::StatusCode code) {
    msgs.push_back(std::move(m));
    expected.push_back({id, code});
  };
  // Wrong declared size; a real image of the wrong size; undecodable bytes.
  v1::ClientMessage m = KeyframeMessage(seq, 0, 10);
  m.mutable_keyframe()->mutable_image()->set_width(640);
  add(m, 10, grpc::StatusCode::INVALID_ARGUMENT);
  m = KeyframeMessage(seq, 0, 11);
  m.mutable_keyframe()->mutable_image()->set_codec(v1::EncodedImage::CODEC_PNG);
  m.mutable_keyframe()->mutable_image()->set_data(*EncodePng(ImageRgb(100, 80)));
  add(m, 11, grpc::StatusCode::INVALID_ARGUMENT);
  m = KeyframeMessage(seq, 0, 12);
  m.mutable_keyframe()->mutable_image()->set_data("this is not a jpeg at all");
  add(m, 12, grpc::StatusCode::INVALID_ARGUMENT);
  m = KeyframeMessage(seq, 0, 13);
  m.mutable_keyframe()->mutable_image()->set_data(m.keyframe().image().data().substr(0, 300));
  add(m, 13, grpc::StatusCode::INVALID_ARGUMENT);
  m = KeyframeMessage(seq, 0, 14);
  m.mutable_keyframe()->mutable_image()->set_codec(v1::EncodedImage::CODEC_UNSPECIFIED);
  add(m, 14, grpc::StatusCode::INVALID_ARGUMENT);
  // NaN and non-unit quaternions.
  m = KeyframeMessage(seq, 0, 15);
  m.mutable_keyframe()->mutable_pose()->set_qx(std::nan(""));
  add(m, 15, grpc::StatusCode::INVALID_ARGUMENT);
  m = KeyframeMessage(seq, 0, 16);
  m.mutable_keyframe()->mutable_pose()->set_qw(3.0);
  add(m, 16, grpc::StatusCode::INVALID_ARGUMENT);
  // Sensor depth that is not a 16-bit PNG, or of the wrong size.
  m = KeyframeMessage(seq, 0, 17);
  m.mutable_keyframe()->mutable_sensor_depth()->set_png16(*EncodePng(ImageU8(320, 240)));
  add(m, 17, grpc::StatusCode::INVALID_ARGUMENT);
  m = KeyframeMessage(seq, 0, 18);
  m.mutable_keyframe()->mutable_sensor_depth()->set_scale(0);
  add(m, 18, grpc::StatusCode::INVALID_ARGUMENT);
  // A good one, then a duplicate and an out-of-order id.
  add(KeyframeMessage(seq, 0, 20), 20, grpc::StatusCode::OK);
  add(KeyframeMessage(seq, 1, 20), 20, grpc::StatusCode::ALREADY_EXISTS);
  add(KeyframeMessage(seq, 1, 19), 19, grpc::StatusCode::FAILED_PRECONDITION);
  // Windows: unknown member, NaN pose, unordered members, empty.
  v1::ClientMessage w;
  w.mutable_window()->add_members()->set_keyframe_id(99);
  w.mutable_window()->mutable_members(0)->mutable_pose()->set_qw(1);
  add(w, 99, grpc::StatusCode::NOT_FOUND);
  w.Clear();
  auto* member = w.mutable_window()->add_members();
  member->set_keyframe_id(20);
  member->mutable_pose()->set_tx(std::nan(""));
  member->mutable_pose()->set_qw(1);
  add(w, 20, grpc::StatusCode::INVALID_ARGUMENT);
  w.Clear();
  w.mutable_window();
  add(w, 0, grpc::StatusCode::INVALID_ARGUMENT);
  v1::ClientMessage marg;
  marg.mutable_marginalized()->add_keyframe_ids(77);
  add(marg, 77, grpc::StatusCode::NOT_FOUND);
  add(v1::ClientMessage(), 0, grpc::StatusCode::INVALID_ARGUMENT);  // no payload
  // The session goes on: a good keyframe and window are fused.
  add(KeyframeMessage(seq, 1, 21), 21, grpc::StatusCode::OK);
  v1::ClientMessage good = WindowMessage(seq, 0, 1);
  good.mutable_window()->mutable_members(0)->set_keyframe_id(20);
  good.mutable_window()->mutable_members(1)->set_keyframe_id(21);
  msgs.push_back(good);

  const TrackResult r = RunTrack(stub_.get(), s.session_id(), s.token(), msgs);
  ASSERT_TRUE(r.status.ok()) << r.status.error_message();
  // Answers come in message order (one lane per session).
  size_t next = 0;
  for (const auto& st : r.statuses) {
    if (st.code() == Code::KeyframeStatus_Code_CODE_FUSED || st.code() == Code::KeyframeStatus_Code_CODE_SKIPPED) continue;
    ASSERT_LT(next, expected.size());
    const auto [id, code] = expected[next++];
    EXPECT_EQ(st.keyframe_id(), id) << st.message();
    if (code == grpc::StatusCode::OK) {
      EXPECT_EQ(st.code(), Code::KeyframeStatus_Code_CODE_RECEIVED) << st.message();
    } else {
      EXPECT_EQ(st.code(), Code::KeyframeStatus_Code_CODE_ERROR);
      EXPECT_EQ(st.error_code(), int(code)) << "keyframe " << id << ": " << st.message();
      EXPECT_FALSE(st.message().empty());
    }
  }
  EXPECT_EQ(next, expected.size());
  EXPECT_NE(r.Last(20, Code::KeyframeStatus_Code_CODE_FUSED), nullptr);
  EXPECT_EQ(r.depths.size(), 1u);
  const v1::SessionInfo info = Describe(s);
  EXPECT_EQ(info.keyframes(), 2u);
  EXPECT_EQ(info.keyframes_fused(), 1u);
}

// Limits that waiting cannot lift refuse for good (no retry_after_s): too
// many sessions and a message over the size limit with RESOURCE_EXHAUSTED
// from the call, a session at its keyframe limit with FAILED_PRECONDITION
// for the keyframe (stored keyframes are never removed).
TEST_F(MappingServerTest, LimitsRefuseWithTheirCodes) {
  ServerOptions o;
  o.max_sessions = 2;
  o.session.max_keyframes = 2;
  o.max_receive_message_bytes = 256 << 10;
  StartServer(o);
  const Sequence seq = MakeSequence(61, 3);
  const v1::OpenSessionResponse s = Open(seq.camera);
  (void)Open(seq.camera);
  {
    grpc::ClientContext ctx;
    v1::OpenSessionRequest req;
    *req.mutable_camera() = CameraProto(seq.camera);
    v1::OpenSessionResponse resp;
    EXPECT_EQ(stub_->OpenSession(&ctx, req, &resp).error_code(), grpc::StatusCode::RESOURCE_EXHAUSTED);
  }
  // Too many keyframes for the session.
  TrackResult r = RunTrack(stub_.get(), s.session_id(), s.token(),
                           {KeyframeMessage(seq, 0, 1), KeyframeMessage(seq, 1, 2), KeyframeMessage(seq, 2, 3)});
  ASSERT_TRUE(r.status.ok());
  const v1::KeyframeStatus* third = r.Last(3, Code::KeyframeStatus_Code_CODE_ERROR);
  ASSERT_NE(third, nullptr);
  EXPECT_EQ(third->error_code(), int(grpc::StatusCode::FAILED_PRECONDITION)) << third->message();
  EXPECT_EQ(third->retry_after_s(), 0.0);
  EXPECT_NE(third->message().find("limit of 2 keyframes"), std::string::npos) << third->message();
  // An oversized message ends the stream; the session stays usable.
  v1::ClientMessage big = KeyframeMessage(seq, 2, 3);
  big.mutable_keyframe()->mutable_image()->set_data(std::string(300 << 10, 'x'));
  r = RunTrack(stub_.get(), s.session_id(), s.token(), {big});
  EXPECT_EQ(r.status.error_code(), grpc::StatusCode::RESOURCE_EXHAUSTED) << r.status.error_message();
  r = RunTrack(stub_.get(), s.session_id(), s.token(), {WindowMessage(seq, 0, 1)});
  EXPECT_TRUE(r.status.ok());
  EXPECT_NE(r.Last(1, Code::KeyframeStatus_Code_CODE_FUSED), nullptr);
}

// The byte-rate limit (a token bucket of max_bytes_per_s, burst_s deep):
// a keyframe that finds too few bytes in the bucket is refused for now with
// RESOURCE_EXHAUSTED and retry_after_s, the time until the bucket holds it;
// one larger than the full bucket can never pass: INVALID_ARGUMENT, final,
// with its size and the limit in the message.
TEST_F(MappingServerTest, ByteRateRefusalSaysWhenToRetryAndAnOversizedKeyframeIsFinal) {
  const Sequence seq = MakeSequence(63, 2);
  const v1::ClientMessage kf1 = KeyframeMessage(seq, 0, 1);
  const v1::ClientMessage kf2 = KeyframeMessage(seq, 1, 2);
  const double b1 = double(kf1.ByteSizeLong()), b2 = double(kf2.ByteSizeLong());
  ServerOptions o;
  o.session.max_bytes_per_s = b1;  // a keyframe a second
  o.session.burst_s = 1.5;
  StartServer(o);
  const double cap = 1.5 * b1;
  const v1::OpenSessionResponse s = Open(seq.camera);
  v1::ClientMessage big = KeyframeMessage(seq, 1, 3);
  big.mutable_keyframe()->mutable_image()->set_data(std::string(size_t(cap), 'x'));
  const size_t big_bytes = big.ByteSizeLong();
  const TrackResult r = RunTrack(stub_.get(), s.session_id(), s.token(), {kf1, kf2, big});
  ASSERT_TRUE(r.status.ok()) << r.status.error_message();
  EXPECT_NE(r.Last(1, Code::KeyframeStatus_Code_CODE_RECEIVED), nullptr);
  // Keyframe 2 found cap - b1 (plus what trickled in meanwhile) in the bucket.
  const v1::KeyframeStatus* second = r.Last(2, Code::KeyframeStatus_Code_CODE_ERROR);
  ASSERT_NE(second, nullptr);
  EXPECT_EQ(second->error_code(), int(grpc::StatusCode::RESOURCE_EXHAUSTED)) << second->message();
  const double need_s = (b2 - (cap - b1)) / b1;
  EXPECT_GT(second->retry_after_s(), 0.0);
  EXPECT_LE(second->retry_after_s(), need_s + 0.0011);  // rounded up to the millisecond
  EXPECT_GE(second->retry_after_s(), need_s - 0.3);     // the bucket refills while the stream runs
  EXPECT_NE(second->message().find("rate limit"), std::string::npos) << second->message();
  // The oversized one: final, and the message says both numbers.
  const v1::KeyframeStatus* third = r.Last(3, Code::KeyframeStatus_Code_CODE_ERROR);
  ASSERT_NE(third, nullptr);
  EXPECT_EQ(third->error_code(), int(grpc::StatusCode::INVALID_ARGUMENT)) << third->message();
  EXPECT_EQ(third->retry_after_s(), 0.0);
  char cap_text[48];
  std::snprintf(cap_text, sizeof cap_text, "%.0f bytes", cap);
  EXPECT_NE(third->message().find(std::to_string(big_bytes) + " bytes"), std::string::npos) << third->message();
  EXPECT_NE(third->message().find(cap_text), std::string::npos) << third->message();
  EXPECT_EQ(Describe(s).keyframes(), 1u);
}

// A message that finds the session's work queue full (one ordered job here,
// taken by a keyframe while a map job holds the lane) is dropped with
// RESOURCE_EXHAUSTED and retry_after_s, named by what it concerns: a window
// by its reference keyframe, a marginalisation notice by its first id. The
// window written again once the queue drains is fused.
TEST_F(MappingServerTest, MessagesRefusedForAFullQueueNameTheirKeyframeAndPass) {
  MapJobGate gate;
  ServerOptions o;
  o.scheduler.max_ordered_per_lane = 1;
  o.map.mesh_interval_s = 0;  // no housekeeping flush jobs in the queue
  o.map.depth_observer = gate.Observer();
  StartServer(o);
  const Sequence seq = MakeSequence(65, 3);
  const v1::OpenSessionResponse s = Open(seq.camera);
  grpc::ClientContext ctx;
  ctx.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(60));
  bool written = false;
  auto stream = OpenTrack(stub_.get(), &ctx, s.session_id(), s.token(), &written);
  ASSERT_TRUE(written);
  v1::ServerMessage m;
  auto next_status = [&]() -> v1::KeyframeStatus {
    while (stream->Read(&m)) {
      if (m.has_status()) return m.status();
    }
    ADD_FAILURE() << "the stream ended";
    return {};
  };
  // One at a time: the second would find the first's ingest job still
  // queued (the queue's one place) on a loaded machine.
  ASSERT_TRUE(stream->Write(KeyframeMessage(seq, 0, 1)));
  EXPECT_EQ(next_status().code(), Code::KeyframeStatus_Code_CODE_RECEIVED);
  ASSERT_TRUE(stream->Write(KeyframeMessage(seq, 1, 2)));
  EXPECT_EQ(next_status().code(), Code::KeyframeStatus_Code_CODE_RECEIVED);
  ASSERT_TRUE(stream->Write(WindowMessage(seq, 0, 1)));  // reference 1: its map job is held
  ASSERT_TRUE(gate.WaitHeld(30));
  ASSERT_TRUE(stream->Write(KeyframeMessage(seq, 2, 3)));  // takes the queue's one place
  ASSERT_TRUE(stream->Write(WindowMessage(seq, 1, 2)));    // members 2, 3: reference 2
  v1::ClientMessage marg;
  marg.mutable_marginalized()->add_keyframe_ids(1);
  ASSERT_TRUE(stream->Write(marg));
  for (uint64_t id : {2u, 1u}) {
    const v1::KeyframeStatus refused = next_status();
    EXPECT_EQ(refused.keyframe_id(), id) << refused.message();
    EXPECT_EQ(refused.code(), Code::KeyframeStatus_Code_CODE_ERROR);
    EXPECT_EQ(refused.error_code(), int(grpc::StatusCode::RESOURCE_EXHAUSTED));
    EXPECT_GT(refused.retry_after_s(), 0.0);
    EXPECT_NE(refused.message().find("work queue is full"), std::string::npos) << refused.message();
    EXPECT_NE(refused.message().find(id == 2 ? "window" : "marginalisation"), std::string::npos) << refused.message();
  }
  gate.Open();
  // The held job answers for 1, then keyframe 3 is stored.
  std::map<uint64_t, Code> got;
  while (!(got.count(1) && got.count(3))) {
    const v1::KeyframeStatus st = next_status();
    if (st.code() == Code::KeyframeStatus_Code_CODE_UNSPECIFIED) break;
    got[st.keyframe_id()] = st.code();
  }
  EXPECT_EQ(got[1], Code::KeyframeStatus_Code_CODE_FUSED);
  EXPECT_EQ(got[3], Code::KeyframeStatus_Code_CODE_RECEIVED);
  ASSERT_TRUE(stream->Write(WindowMessage(seq, 1, 2)));  // the refused window again
  const v1::KeyframeStatus again = next_status();
  EXPECT_EQ(again.keyframe_id(), 2u) << again.message();
  EXPECT_EQ(again.code(), Code::KeyframeStatus_Code_CODE_FUSED) << again.message();
  ASSERT_TRUE(stream->Write(marg));  // (after the answer: the queue has one place)
  stream->WritesDone();
  while (stream->Read(&m)) {
    if (m.has_status()) {
      EXPECT_NE(m.status().code(), Code::KeyframeStatus_Code_CODE_ERROR) << m.status().message();
    }
  }
  EXPECT_TRUE(stream->Finish().ok());
  EXPECT_EQ(Describe(s).keyframes_fused(), 2u);
}

TEST_F(MappingServerTest, ClientDisconnectingMidStreamLeavesTheSessionUsable) {
  const Sequence seq = MakeSequence(71, 4);
  const v1::OpenSessionResponse s = Open(seq.camera);
  {
    grpc::ClientContext ctx;
    bool written = false;
    auto stream = OpenTrack(stub_.get(), &ctx, s.session_id(), s.token(), &written);
    ASSERT_TRUE(written);
    ASSERT_TRUE(stream->Write(KeyframeMessage(seq, 0, 1)));
    ASSERT_TRUE(stream->Write(WindowMessage(seq, 0, 0)));
    v1::ServerMessage m;
    ASSERT_TRUE(stream->Read(&m));  // RECEIVED
    // A second tracking stream on the same session is refused while this one is open.
    EXPECT_EQ(RunTrack(stub_.get(), s.session_id(), s.token(), {}).status.error_code(),
              grpc::StatusCode::FAILED_PRECONDITION);
    ctx.TryCancel();
    EXPECT_EQ(stream->Finish().error_code(), grpc::StatusCode::CANCELLED);
  }
  // The server notices and the session takes a new stream.
  TrackResult r;
  for (int attempt = 0; attempt < 100; ++attempt) {
    r = RunTrack(stub_.get(), s.session_id(), s.token(), {KeyframeMessage(seq, 1, 2), WindowMessage(seq, 0, 1)});
    if (r.status.error_code() != grpc::StatusCode::FAILED_PRECONDITION) break;
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
  }
  ASSERT_TRUE(r.status.ok()) << r.status.error_message();
  EXPECT_NE(r.Last(2, Code::KeyframeStatus_Code_CODE_RECEIVED), nullptr);
  EXPECT_EQ(Describe(s).keyframes(), 2u);
}

// A Track stream kept open by its client, read on its own thread: what it
// got, and when the server ended it.
class OpenStream {
 public:
  OpenStream(v1::Mapping::Stub* stub, const std::string& session_id, const std::string& token) {
    ctx_.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(60));
    stream_ = OpenTrack(stub, &ctx_, session_id, token, &first_written_);
    reader_ = std::thread([this] {
      v1::ServerMessage m;
      while (stream_->Read(&m)) {
        std::lock_guard<std::mutex> lock(mutex_);
        if (m.has_status()) statuses_.push_back(m.status());
        cv_.notify_all();
      }
      std::lock_guard<std::mutex> lock(mutex_);
      ended_ = true;
      cv_.notify_all();
    });
  }
  ~OpenStream() {
    ctx_.TryCancel();
    if (reader_.joinable()) reader_.join();
  }
  bool first_written() const { return first_written_; }
  TrackStream* stream() { return stream_.get(); }
  // Waits for a status of keyframe `id` with `code`.
  bool WaitFor(uint64_t id, Code code, double timeout_s) {
    std::unique_lock<std::mutex> lock(mutex_);
    return cv_.wait_for(lock, std::chrono::duration<double>(timeout_s), [&] {
      return std::any_of(statuses_.begin(), statuses_.end(),
                         [&](const v1::KeyframeStatus& s) { return s.keyframe_id() == id && s.code() == code; });
    });
  }
  // True once the server ended the stream (within timeout_s); *status then
  // holds how. Cancels it otherwise (so that nothing hangs).
  bool WaitEnded(double timeout_s, grpc::Status* status) {
    {
      std::unique_lock<std::mutex> lock(mutex_);
      if (!cv_.wait_for(lock, std::chrono::duration<double>(timeout_s), [&] { return ended_; })) {
        lock.unlock();
        ctx_.TryCancel();
        reader_.join();
        *status = stream_->Finish();
        return false;
      }
    }
    reader_.join();
    *status = stream_->Finish();
    return true;
  }

 private:
  grpc::ClientContext ctx_;
  std::unique_ptr<TrackStream> stream_;
  bool first_written_ = false;
  std::thread reader_;
  std::mutex mutex_;
  std::condition_variable cv_;
  std::vector<v1::KeyframeStatus> statuses_;
  bool ended_ = false;
};

// CloseSession ends the session's open Track stream at once (not at the
// client's next write), with the code a new Track call on the closed
// session gets and a message saying so: saved -> FAILED_PRECONDITION naming
// where (load it first); discarded -> NOT_FOUND.
TEST_F(MappingServerTest, ClosingASessionEndsItsOpenTrackStream) {
  const Sequence seq = MakeSequence(87, 2);
  for (const bool discard : {false, true}) {
    SCOPED_TRACE(discard ? "discarded" : "saved");
    const v1::OpenSessionResponse s = Open(seq.camera);
    OpenStream open(stub_.get(), s.session_id(), s.token());
    ASSERT_TRUE(open.first_written());
    ASSERT_TRUE(open.stream()->Write(KeyframeMessage(seq, 0, 1)));
    ASSERT_TRUE(open.WaitFor(1, Code::KeyframeStatus_Code_CODE_RECEIVED, 10));  // attached and working
    // The client writes nothing more; another call closes the session.
    const auto t0 = std::chrono::steady_clock::now();
    v1::CloseSessionResponse resp;
    ASSERT_TRUE(CloseSession(stub_.get(), s.session_id(), s.token(), discard, &resp).ok());
    grpc::Status ended;
    ASSERT_TRUE(open.WaitEnded(3.0, &ended)) << "the stream stayed open after CloseSession";
    const double took = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    std::printf("%s: stream ended %.3f s after CloseSession was called: %d %s\n", discard ? "discard" : "save", took,
                int(ended.error_code()), ended.error_message().c_str());
    EXPECT_LT(took, 3.0);
    const grpc::Status again = RunTrack(stub_.get(), s.session_id(), s.token(), {}).status;
    EXPECT_EQ(ended.error_code(), again.error_code()) << again.error_message();
    EXPECT_NE(ended.error_message().find("session " + s.session_id() + " was closed"), std::string::npos)
        << ended.error_message();
    if (discard) {
      EXPECT_EQ(ended.error_code(), grpc::StatusCode::NOT_FOUND);
      EXPECT_NE(ended.error_message().find("discarded"), std::string::npos) << ended.error_message();
    } else {
      EXPECT_EQ(ended.error_code(), grpc::StatusCode::FAILED_PRECONDITION);
      ASSERT_FALSE(resp.saved_path().empty());
      EXPECT_NE(ended.error_message().find("saved to " + resp.saved_path()), std::string::npos)
          << ended.error_message();
      EXPECT_NE(ended.error_message().find("LoadSession"), std::string::npos) << ended.error_message();
    }
  }
  EXPECT_EQ(server_->num_open_sessions(), 0u);
}

// A close racing with a client that writes as fast as it can (keyframes,
// windows, from its own thread) and a stream just being opened: every
// stream ends within a bounded time with the closed session's status, and
// the server neither crashes nor hangs (the next test's server starts).
TEST_F(MappingServerTest, ACloseRacingWithStreamTrafficEndsTheStream) {
  const Sequence seq = MakeSequence(89, 3);
  std::vector<v1::ClientMessage> traffic;
  for (size_t i = 0; i < seq.frames.size(); ++i) {
    traffic.push_back(KeyframeMessage(seq, i, i + 1));
    traffic.push_back(WindowMessage(seq, 0, i));
  }
  for (int round = 0; round < 6; ++round) {
    SCOPED_TRACE("round " + std::to_string(round));
    const v1::OpenSessionResponse s = Open(seq.camera);
    OpenStream open(stub_.get(), s.session_id(), s.token());
    ASSERT_TRUE(open.first_written());
    std::atomic<bool> stop{false};
    std::atomic<int> written{0};
    std::thread writer([&] {
      for (size_t k = 0; !stop.load(); ++k) {
        if (!open.stream()->Write(traffic[k % traffic.size()])) break;  // ended by the server
        ++written;
      }
    });
    // Rounds vary when the close lands: at once (maybe before the stream
    // is attached), or while messages go through.
    if (round % 2 == 1) std::this_thread::sleep_for(std::chrono::milliseconds(20 * round));
    const auto t0 = std::chrono::steady_clock::now();
    // The close waits for the session's queued work (keyframes, a map job).
    ASSERT_TRUE(CloseSession(stub_.get(), s.session_id(), s.token()).ok());
    const auto closed = std::chrono::steady_clock::now();
    grpc::Status ended;
    const bool in_time = open.WaitEnded(3.0, &ended);
    stop = true;
    writer.join();
    ASSERT_TRUE(in_time) << "the stream stayed open after CloseSession";
    std::printf("round %d: %d messages written; CloseSession took %.3f s, the stream ended %.3f s after: %s\n", round,
                written.load(), std::chrono::duration<double>(closed - t0).count(),
                std::chrono::duration<double>(std::chrono::steady_clock::now() - closed).count(),
                ended.error_message().c_str());
    EXPECT_EQ(ended.error_code(), grpc::StatusCode::FAILED_PRECONDITION) << ended.error_message();
    const std::string& why = ended.error_message();
    if (round % 2 == 1) {
      // Attached and busy when the close came: ended by it.
      EXPECT_NE(why.find("session " + s.session_id() + " was closed (CloseSession) and saved to "), std::string::npos)
          << why;
    } else {
      // A close at once may come before the first message is read: the
      // stream then gets what a new Track call on the closing or closed
      // session gets.
      EXPECT_TRUE(why.find("session " + s.session_id() + " was closed") != std::string::npos ||
                  why.find("session " + s.session_id() + " is being closed") != std::string::npos ||
                  why.find("session " + s.session_id() + " is saved but not open") != std::string::npos)
          << why;
    }
  }
  EXPECT_EQ(server_->num_open_sessions(), 0u);
}

TEST_F(MappingServerTest, IdleSessionsAreSavedAndExpire) {
  ServerOptions o;
  o.idle_timeout_s = 0.3;
  StartServer(o);
  const Sequence seq = MakeSequence(81, 3);
  const v1::OpenSessionResponse s = Open(seq.camera);
  ASSERT_TRUE(RunTrack(stub_.get(), s.session_id(), s.token(), SessionMessages(seq)).status.ok());
  const uint64_t blocks = Describe(s).blocks();
  for (int i = 0; i < 100 && server_->num_open_sessions() > 0; ++i) {
    std::this_thread::sleep_for(std::chrono::milliseconds(50));
  }
  ASSERT_EQ(server_->num_open_sessions(), 0u);
  v1::ListSessionsResponse list;
  for (int i = 0; i < 100 && list.sessions_size() == 0; ++i) {  // saving runs after it left the open set
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
    grpc::ClientContext ctx;
    ASSERT_TRUE(stub_->ListSessions(&ctx, {}, &list).ok());
  }
  ASSERT_EQ(list.sessions_size(), 1);
  EXPECT_EQ(list.sessions(0).state(), v1::SessionInfo::STATE_SAVED);
  // Loading brings it back with new tokens and the same map.
  grpc::ClientContext lctx;
  SetToken(&lctx, s.token());
  v1::LoadSessionRequest req;
  req.set_session_id(s.session_id());
  v1::OpenSessionResponse loaded;
  grpc::Status st = stub_->LoadSession(&lctx, req, &loaded);
  ASSERT_TRUE(st.ok()) << st.error_message();
  EXPECT_NE(loaded.token(), s.token());
  EXPECT_EQ(loaded.acknowledged_keyframes_size(), 3);
  EXPECT_EQ(Describe(loaded).blocks(), blocks);
}

// LoadSession applies the server's current session.max_blocks to a saved
// session, as OpenSession does: a budget saved under a larger limit is cut
// to this server's (DescribeSession says so, fusion stays within it, and the
// session is saved with it); a smaller saved budget is kept; a saved map
// that already holds more blocks than the limit is refused with
// FAILED_PRECONDITION naming both numbers, and its files are left as saved.
TEST_F(MappingServerTest, LoadSessionCapsTheSavedBlockBudgetAtTheServersLimit) {
  const Sequence seq = MakeSequence(83, 6);
  const std::string store = stores_.back();
  v1::OpenSessionResponse s;
  {
    grpc::ClientContext ctx;
    v1::OpenSessionRequest req;
    *req.mutable_camera() = CameraProto(seq.camera);
    req.mutable_map()->set_voxel_size(0.05f);  // a few hundred blocks: fast to fuse and mesh
    req.set_protocol_version(1);
    ASSERT_TRUE(stub_->OpenSession(&ctx, req, &s).ok());
  }
  EXPECT_EQ(Describe(s).map().max_blocks(), 200000u);  // the default limit
  std::vector<v1::ClientMessage> first = SessionMessages(seq);
  first.resize(6);  // keyframes 1-3 with their windows
  ASSERT_TRUE(RunTrack(stub_.get(), s.session_id(), s.token(), first, /*paced=*/true).status.ok());
  const uint64_t saved_blocks = Describe(s).blocks();
  std::printf("saved map: %llu blocks\n", static_cast<unsigned long long>(saved_blocks));
  ASSERT_GT(saved_blocks, 20u);
  ASSERT_TRUE(CloseSession(stub_.get(), s.session_id(), s.token()).ok());
  auto load = [&](const std::string& token, v1::OpenSessionResponse* out) {
    grpc::ClientContext ctx;
    SetToken(&ctx, token);
    v1::LoadSessionRequest req;
    req.set_session_id(s.session_id());
    return stub_->LoadSession(&ctx, req, out);
  };
  auto restart = [&](int max_blocks) {
    server_.reset();
    ServerOptions o;
    o.store_dir = store;
    o.session.max_blocks = max_blocks;
    StartServer(o);
  };

  // A limit below what the map holds: refused, with the numbers.
  const int too_small = int(saved_blocks) - 1;
  restart(too_small);
  v1::OpenSessionResponse refused;
  grpc::Status st = load(s.token(), &refused);
  EXPECT_EQ(st.error_code(), grpc::StatusCode::FAILED_PRECONDITION) << st.error_message();
  EXPECT_NE(st.error_message().find("holds " + std::to_string(saved_blocks) + " TSDF blocks"), std::string::npos)
      << st.error_message();
  EXPECT_NE(st.error_message().find("limit of " + std::to_string(too_small) + " (session.max_blocks"),
            std::string::npos)
      << st.error_message();
  EXPECT_NE(st.error_message().find("saved with a budget of 200000"), std::string::npos) << st.error_message();
  EXPECT_EQ(server_->num_open_sessions(), 0u);

  // A limit above what it holds, below the saved budget: the session gets the limit.
  const int cap = int(saved_blocks) + 20;  // the last 3 keyframes add 44 blocks (measured)
  restart(cap);
  v1::OpenSessionResponse loaded;
  st = load(s.token(), &loaded);
  ASSERT_TRUE(st.ok()) << st.error_message();
  v1::SessionInfo info = Describe(loaded);
  EXPECT_EQ(info.map().max_blocks(), uint32_t(cap));
  EXPECT_EQ(info.blocks(), saved_blocks);
  // The saved file is left as it was: the cap is the loaded map's only.
  auto file = tsdf::TsdfMap::ReadFileInfo(store + "/" + s.session_id() + "/map.tsdf");
  ASSERT_TRUE(file.ok()) << file.status().ToString();
  EXPECT_EQ(file->options.max_blocks, 200000);
  // Fusing on stays within it (map.budget_policy: evict the farthest).
  std::vector<v1::ClientMessage> rest = SessionMessages(seq);
  rest.erase(rest.begin(), rest.begin() + 6);
  const TrackResult r = RunTrack(stub_.get(), s.session_id(), loaded.token(), rest, /*paced=*/true);
  ASSERT_TRUE(r.status.ok()) << r.status.error_message();
  for (const auto& k : r.statuses) EXPECT_NE(k.code(), Code::KeyframeStatus_Code_CODE_ERROR) << k.message();
  info = Describe(loaded);
  std::printf("after 3 more keyframes: %llu blocks of a budget of %d\n",
              static_cast<unsigned long long>(info.blocks()), cap);
  EXPECT_EQ(info.keyframes_fused(), seq.frames.size() - 1);
  EXPECT_LE(info.blocks(), uint64_t(cap));
  EXPECT_EQ(info.blocks(), uint64_t(cap));  // the budget was the bound, not the scene

  // Saved with the capped budget: a server with a larger limit keeps it.
  ASSERT_TRUE(CloseSession(stub_.get(), s.session_id(), loaded.token()).ok());
  restart(500000);
  v1::OpenSessionResponse again;
  st = load(loaded.token(), &again);
  ASSERT_TRUE(st.ok()) << st.error_message();
  EXPECT_EQ(Describe(again).map().max_blocks(), uint32_t(cap));
}

}  // namespace
}  // namespace tandem::service
