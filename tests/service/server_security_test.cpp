// The tandem_server process against hostile or careless clients: every call
// on a session needs its token and the viewer token is read-only; each bad
// input of issue #6 gets its gRPC status with a message, the session goes
// on, and the process never dies.
#include <chrono>
#include <cmath>
#include <filesystem>
#include <thread>

#include <gtest/gtest.h>

#include "service_test_utils.h"
#include "tandem/common/io.h"
#include "tandem/service/image_codec.h"
#include "test_utils.h"

namespace tandem::service {
namespace {

using namespace testing;
using Code = v1::KeyframeStatus::Code;

// A small message limit so that "oversized" is cheap to send.
constexpr char kConfig[] =
    "max_receive_message_bytes: 1048576\n"
    "log_events: true\n"
    "scheduler:\n"
    "  num_workers: 1\n";

class ServerSecurityTest : public ::testing::Test {
 protected:
  static void SetUpTestSuite() { seq_ = new Sequence(MakeSequence(17, 3)); }
  static void TearDownTestSuite() { delete seq_; }
  void SetUp() override {
    store_ = tandem::testing::MakeTempDir("server_security_test");
    server_ = LaunchServer(TANDEM_SERVER_EXE, store_, kConfig);
    ASSERT_GT(server_.port, 0) << "tandem_server did not start: " << server_.Log();
    stub_ = Connect(server_.port);
  }
  void TearDown() override {
    stub_.reset();
    EXPECT_TRUE(server_.Alive()) << "the server died: " << server_.Log();
    EXPECT_EQ(server_.Terminate(), 0) << server_.Log();
    (void)tandem::RemoveTree(store_);
    std::filesystem::remove(store_ + "_server.yaml");
    std::filesystem::remove(store_ + "_server.log");
  }
  v1::OpenSessionResponse Open() {
    grpc::ClientContext ctx;
    v1::OpenSessionRequest req;
    *req.mutable_camera() = CameraProto(seq_->camera);
    v1::OpenSessionResponse resp;
    grpc::Status st = stub_->OpenSession(&ctx, req, &resp);
    EXPECT_TRUE(st.ok()) << st.error_message();
    return resp;
  }
  grpc::Status Describe(const std::string& id, const std::string& token, v1::SessionInfo* info = nullptr) {
    grpc::ClientContext ctx;
    if (!token.empty()) SetToken(&ctx, token);
    v1::SessionRef ref;
    ref.set_session_id(id);
    v1::SessionInfo local;
    return stub_->DescribeSession(&ctx, ref, info ? info : &local);
  }
  grpc::Status Save(const std::string& id, const std::string& token) {
    grpc::ClientContext ctx;
    if (!token.empty()) SetToken(&ctx, token);
    v1::SessionRef ref;
    ref.set_session_id(id);
    v1::SaveSessionResponse resp;
    return stub_->SaveSession(&ctx, ref, &resp);
  }
  grpc::Status Close(const std::string& id, const std::string& token, bool discard = false) {
    return CloseSession(stub_.get(), id, token, discard);
  }
  grpc::Status Load(const std::string& id, const std::string& token, v1::OpenSessionResponse* out = nullptr) {
    grpc::ClientContext ctx;
    if (!token.empty()) SetToken(&ctx, token);
    v1::LoadSessionRequest req;
    req.set_session_id(id);
    v1::OpenSessionResponse local;
    return stub_->LoadSession(&ctx, req, out ? out : &local);
  }
  grpc::Status Download(const std::string& id, const std::string& token,
                        v1::DownloadMeshRequest::Format format = v1::DownloadMeshRequest::FORMAT_PLY,
                        v1::MeshFile* out = nullptr) {
    grpc::ClientContext ctx;
    if (!token.empty()) SetToken(&ctx, token);
    v1::DownloadMeshRequest req;
    req.set_session_id(id);
    req.set_format(format);
    v1::MeshFile local;
    return stub_->DownloadMesh(&ctx, req, out ? out : &local);
  }
  grpc::Status Subscribe(const std::string& id, const std::string& token, uint64_t since = 0) {
    if (since == 0) return TakeSnapshot(stub_.get(), id, token).status;
    grpc::ClientContext ctx;
    ctx.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(10));
    if (!token.empty()) SetToken(&ctx, token);
    v1::SubscribeMeshRequest req;
    req.set_session_id(id);
    req.set_since_generation(since);
    auto reader = stub_->SubscribeMesh(&ctx, req);
    v1::MeshUpdate u;
    while (reader->Read(&u)) {
    }
    return reader->Finish();
  }

  static Sequence* seq_;
  std::string store_;
  ServerProcess server_;
  std::unique_ptr<v1::Mapping::Stub> stub_;
};
Sequence* ServerSecurityTest::seq_ = nullptr;

// A refusal: the code, and a message that says something.
#define EXPECT_REFUSED(status_expr, code)                                            \
  do {                                                                               \
    const grpc::Status refused_ = (status_expr);                                     \
    EXPECT_EQ(refused_.error_code(), code) << #status_expr << ": " << refused_.error_message(); \
    EXPECT_GT(refused_.error_message().size(), 10u) << #status_expr;                 \
  } while (0)

TEST_F(ServerSecurityTest, EveryCallOnASessionNeedsItsTokenAndTheViewerTokenIsReadOnly) {
  const v1::OpenSessionResponse s = Open();
  const std::string& id = s.session_id();
  ASSERT_TRUE(RunTrack(stub_.get(), id, s.token(), SessionMessages(*seq_), /*paced=*/true).status.ok());

  // No token, a wrong token, the other session's token.
  const v1::OpenSessionResponse other = Open();
  for (const std::string& bad : {std::string(), std::string("0123456789abcdef0123456789abcdef"), other.token(),
                                 other.viewer_token()}) {
    const grpc::StatusCode want = bad.empty() ? grpc::StatusCode::UNAUTHENTICATED : grpc::StatusCode::PERMISSION_DENIED;
    EXPECT_REFUSED(Describe(id, bad), want);
    EXPECT_REFUSED(Save(id, bad), want);
    EXPECT_REFUSED(Close(id, bad), want);
    EXPECT_REFUSED(Load(id, bad), want);
    EXPECT_REFUSED(Download(id, bad), want);
    EXPECT_REFUSED(Subscribe(id, bad), want);
    EXPECT_REFUSED(RunTrack(stub_.get(), id, bad, {}).status, want);
  }

  // The viewer token reads: describe, follow and download the mesh.
  v1::SessionInfo info;
  ASSERT_TRUE(Describe(id, s.viewer_token(), &info).ok());
  EXPECT_EQ(info.keyframes(), 3u);
  const Snapshot snap = TakeSnapshot(stub_.get(), id, s.viewer_token());
  ASSERT_TRUE(snap.status.ok()) << snap.status.error_message();
  EXPECT_GT(snap.blocks.size(), 10u);
  v1::MeshFile ply;
  ASSERT_TRUE(Download(id, s.viewer_token(), v1::DownloadMeshRequest::FORMAT_PLY, &ply).ok());
  EXPECT_GT(ply.triangles(), 100u);
  // ... and cannot write: no keyframes, no save, no close, no load.
  for (const grpc::Status& st : {RunTrack(stub_.get(), id, s.viewer_token(), {KeyframeMessage(*seq_, 0, 10)}).status,
                                 Save(id, s.viewer_token()), Close(id, s.viewer_token()),
                                 Load(id, s.viewer_token())}) {
    EXPECT_EQ(st.error_code(), grpc::StatusCode::PERMISSION_DENIED) << st.error_message();
    EXPECT_NE(st.error_message().find("read-only"), std::string::npos) << st.error_message();
  }
  // Saved and reloaded (new tokens): the old viewer token is refused, the
  // saved one still cannot load.
  ASSERT_TRUE(Close(id, s.token()).ok());
  EXPECT_REFUSED(Load(id, s.viewer_token()), grpc::StatusCode::PERMISSION_DENIED);
  v1::OpenSessionResponse loaded;
  ASSERT_TRUE(Load(id, s.token(), &loaded).ok());
  EXPECT_REFUSED(Describe(id, s.viewer_token()), grpc::StatusCode::PERMISSION_DENIED);
  EXPECT_TRUE(Describe(id, loaded.viewer_token()).ok());
  EXPECT_EQ(RunTrack(stub_.get(), id, loaded.viewer_token(), {}).status.error_code(),
            grpc::StatusCode::PERMISSION_DENIED);
  EXPECT_EQ(loaded.keyframe_states_size(), 3);  // two fused, the newest skipped at the end of the stream
  EXPECT_GT(info.mesh_lattice_step(), 0.0);
}

TEST_F(ServerSecurityTest, BadInputGetsItsStatusAndTheSessionGoesOn) {
  const v1::OpenSessionResponse s = Open();
  const std::string& id = s.session_id();
  std::vector<v1::ClientMessage> msgs;
  std::vector<std::pair<uint64_t, grpc::StatusCode>> expected;
  auto add = [&](v1::ClientMessage m, uint64_t kf, grpc::StatusCode code) {
    msgs.push_back(std::move(m));
    expected.push_back({kf, code});
  };
  auto kf = [&](uint64_t kf_id) { return KeyframeMessage(*seq_, 0, kf_id); };
  // Wrong image sizes: declared, decoded, sensor depth.
  v1::ClientMessage m = kf(10);
  m.mutable_keyframe()->mutable_image()->set_height(241);
  add(m, 10, grpc::StatusCode::INVALID_ARGUMENT);
  m = kf(11);
  m.mutable_keyframe()->mutable_image()->set_data(*EncodeJpeg(ImageRgb(160, 120)));
  add(m, 11, grpc::StatusCode::INVALID_ARGUMENT);
  m = kf(12);
  m.mutable_keyframe()->mutable_sensor_depth()->set_png16(*EncodePng16(ImageU16(160, 120)));
  add(m, 12, grpc::StatusCode::INVALID_ARGUMENT);
  // Undecodable images: random bytes as PNG, a truncated PNG, an empty image.
  m = kf(13);
  m.mutable_keyframe()->mutable_image()->set_codec(v1::EncodedImage::CODEC_PNG);
  m.mutable_keyframe()->mutable_image()->set_data(std::string(5000, '\x89'));
  add(m, 13, grpc::StatusCode::INVALID_ARGUMENT);
  m = kf(14);
  const std::string png = *EncodePng(seq_->frames[0].rgb);
  m.mutable_keyframe()->mutable_image()->set_codec(v1::EncodedImage::CODEC_PNG);
  m.mutable_keyframe()->mutable_image()->set_data(png.substr(0, png.size() / 2));
  add(m, 14, grpc::StatusCode::INVALID_ARGUMENT);
  m = kf(15);
  m.mutable_keyframe()->mutable_image()->clear_data();
  add(m, 15, grpc::StatusCode::INVALID_ARGUMENT);
  // NaN, infinite and non-unit quaternions; NaN brightness.
  m = kf(16);
  m.mutable_keyframe()->mutable_pose()->set_qw(std::nan(""));
  add(m, 16, grpc::StatusCode::INVALID_ARGUMENT);
  m = kf(17);
  m.mutable_keyframe()->mutable_pose()->set_tz(INFINITY);
  add(m, 17, grpc::StatusCode::INVALID_ARGUMENT);
  m = kf(18);
  m.mutable_keyframe()->mutable_pose()->set_qx(0.5);  // |q| > 1
  add(m, 18, grpc::StatusCode::INVALID_ARGUMENT);
  m = kf(19);
  m.mutable_keyframe()->mutable_pose()->set_qw(0);  // |q| = 0 for the identity-ish rotation
  m.mutable_keyframe()->mutable_pose()->set_qx(0);
  m.mutable_keyframe()->mutable_pose()->set_qy(0);
  m.mutable_keyframe()->mutable_pose()->set_qz(0);
  add(m, 19, grpc::StatusCode::INVALID_ARGUMENT);
  m = kf(20);
  m.mutable_keyframe()->mutable_brightness()->set_a(std::nan(""));
  add(m, 20, grpc::StatusCode::INVALID_ARGUMENT);
  // Good keyframes, then a duplicate and out-of-order ids.
  add(kf(30), 30, grpc::StatusCode::OK);
  add(KeyframeMessage(*seq_, 1, 31), 31, grpc::StatusCode::OK);
  add(kf(31), 31, grpc::StatusCode::ALREADY_EXISTS);
  add(kf(25), 25, grpc::StatusCode::FAILED_PRECONDITION);
  add(kf(0), 0, grpc::StatusCode::FAILED_PRECONDITION);
  // Windows: a non-unit and a NaN quaternion, a duplicate member, an unknown one.
  v1::ClientMessage w = WindowMessage(*seq_, 0, 1);
  w.mutable_window()->mutable_members(0)->set_keyframe_id(30);
  w.mutable_window()->mutable_members(1)->set_keyframe_id(31);
  v1::ClientMessage bad = w;
  bad.mutable_window()->mutable_members(1)->mutable_pose()->set_qw(2.0);
  add(bad, 31, grpc::StatusCode::INVALID_ARGUMENT);
  bad = w;
  bad.mutable_window()->mutable_members(0)->mutable_pose()->set_qy(std::nan(""));
  add(bad, 30, grpc::StatusCode::INVALID_ARGUMENT);
  bad = w;
  bad.mutable_window()->mutable_members(1)->set_keyframe_id(30);
  add(bad, 30, grpc::StatusCode::INVALID_ARGUMENT);
  bad = w;
  bad.mutable_window()->mutable_members(1)->set_keyframe_id(32);
  add(bad, 32, grpc::StatusCode::NOT_FOUND);
  v1::ClientMessage marg;
  marg.mutable_marginalized()->add_keyframe_ids(30);
  marg.mutable_marginalized()->add_keyframe_ids(99);
  add(marg, 99, grpc::StatusCode::NOT_FOUND);
  msgs.push_back(w);  // the good window: kf 30 fused

  const TrackResult r = RunTrack(stub_.get(), id, s.token(), msgs);
  ASSERT_TRUE(r.status.ok()) << r.status.error_message();
  size_t next = 0;
  for (const auto& st : r.statuses) {
    if (st.code() == Code::KeyframeStatus_Code_CODE_FUSED || st.code() == Code::KeyframeStatus_Code_CODE_SKIPPED) continue;
    ASSERT_LT(next, expected.size()) << st.keyframe_id() << ": " << st.message();
    const auto [want_id, code] = expected[next++];
    EXPECT_EQ(st.keyframe_id(), want_id) << st.message();
    if (code == grpc::StatusCode::OK) {
      EXPECT_EQ(st.code(), Code::KeyframeStatus_Code_CODE_RECEIVED) << st.message();
    } else {
      EXPECT_EQ(st.code(), Code::KeyframeStatus_Code_CODE_ERROR) << "keyframe " << want_id;
      EXPECT_EQ(st.error_code(), int(code)) << "keyframe " << want_id << ": " << st.message();
      EXPECT_NE(st.message().find(std::to_string(want_id)), std::string::npos)
          << "the message names the keyframe: " << st.message();
    }
  }
  EXPECT_EQ(next, expected.size());
  EXPECT_NE(r.Last(30, Code::KeyframeStatus_Code_CODE_FUSED), nullptr);
  v1::SessionInfo info;
  ASSERT_TRUE(Describe(id, s.viewer_token(), &info).ok());
  EXPECT_EQ(info.keyframes(), 2u);
  EXPECT_EQ(info.keyframes_fused(), 1u);

  // Messages for another session on the stream end it; so does a first
  // message with a payload.
  v1::ClientMessage foreign = WindowMessage(*seq_, 0, 0);
  foreign.set_session_id("0123456789abcdef");
  EXPECT_REFUSED(RunTrack(stub_.get(), id, s.token(), {foreign}).status, grpc::StatusCode::INVALID_ARGUMENT);
  v1::ClientMessage first = kf(40);
  first.set_session_id(id);
  EXPECT_REFUSED(RunTrack(stub_.get(), "", s.token(), {first}).status, grpc::StatusCode::FAILED_PRECONDITION);
  // An oversized message (over max_receive_message_bytes) ends the stream.
  v1::ClientMessage big = kf(41);
  big.mutable_keyframe()->mutable_image()->set_data(std::string(2 << 20, 'x'));
  EXPECT_REFUSED(RunTrack(stub_.get(), id, s.token(), {big}).status, grpc::StatusCode::RESOURCE_EXHAUSTED);
  {
    grpc::ClientContext ctx;
    v1::OpenSessionRequest req;
    *req.mutable_camera() = CameraProto(seq_->camera);
    req.set_client_name(std::string(2 << 20, 'n'));
    v1::OpenSessionResponse resp;
    EXPECT_REFUSED(stub_->OpenSession(&ctx, req, &resp), grpc::StatusCode::RESOURCE_EXHAUSTED);
  }
  // Mesh requests: a format that does not exist, a generation from the future.
  EXPECT_REFUSED(Download(id, s.viewer_token(), v1::DownloadMeshRequest::Format(77)), grpc::StatusCode::INVALID_ARGUMENT);
  EXPECT_REFUSED(Subscribe(id, s.viewer_token(), 1u << 30), grpc::StatusCode::OUT_OF_RANGE);
  // Unknown sessions, malformed ids.
  EXPECT_REFUSED(Describe("feedfeedfeedfeed", s.token()), grpc::StatusCode::NOT_FOUND);
  EXPECT_REFUSED(Download("", s.token()), grpc::StatusCode::INVALID_ARGUMENT);
  EXPECT_REFUSED(Load("../../etc/passwd", s.token()), grpc::StatusCode::INVALID_ARGUMENT);
  EXPECT_REFUSED(Load("feedfeedfeedfeed", s.token()), grpc::StatusCode::NOT_FOUND);

  // The session still works after all of it.
  const TrackResult ok = RunTrack(stub_.get(), id, s.token(), {KeyframeMessage(*seq_, 2, 42), [&] {
                                                                 v1::ClientMessage w2 = w;
                                                                 w2.mutable_window()->add_members()->CopyFrom(
                                                                     WindowMessage(*seq_, 2, 2).window().members(0));
                                                                 w2.mutable_window()->mutable_members(2)->set_keyframe_id(42);
                                                                 return w2;
                                                               }()});
  ASSERT_TRUE(ok.status.ok()) << ok.status.error_message();
  EXPECT_NE(ok.Last(31, Code::KeyframeStatus_Code_CODE_FUSED), nullptr);
  EXPECT_EQ(ok.depths.size(), 1u);
}

TEST_F(ServerSecurityTest, ClosedSessionsAndClientsThatVanishMidStream) {
  // A client that disconnects with messages in flight: the server notices,
  // keeps what it stored, and the session takes a new stream.
  const v1::OpenSessionResponse s = Open();
  {
    grpc::ClientContext ctx;
    bool written = false;
    auto stream = OpenTrack(stub_.get(), &ctx, s.session_id(), s.token(), &written);
    ASSERT_TRUE(written);
    ASSERT_TRUE(stream->Write(KeyframeMessage(*seq_, 0, 1)));
    v1::ServerMessage answer;
    ASSERT_TRUE(stream->Read(&answer));
    EXPECT_EQ(answer.status().code(), Code::KeyframeStatus_Code_CODE_RECEIVED);
    for (size_t i = 1; i < 3; ++i) (void)stream->Write(KeyframeMessage(*seq_, i, i + 1));
    (void)stream->Write(WindowMessage(*seq_, 0, 2));
    ctx.TryCancel();  // gone without a half-close
    EXPECT_EQ(stream->Finish().error_code(), grpc::StatusCode::CANCELLED);
  }
  TrackResult r;
  for (int attempt = 0; attempt < 200; ++attempt) {  // the server notices the cancel
    r = RunTrack(stub_.get(), s.session_id(), s.token(), {});
    if (r.status.error_code() != grpc::StatusCode::FAILED_PRECONDITION) break;
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
  }
  ASSERT_TRUE(r.status.ok()) << r.status.error_message();
  v1::SessionInfo info;
  ASSERT_TRUE(Describe(s.session_id(), s.viewer_token(), &info).ok());
  EXPECT_GE(info.keyframes(), 1u);

  // Closing a session ends its open streams and refuses later calls.
  {
    grpc::ClientContext ctx;
    bool written = false;
    auto stream = OpenTrack(stub_.get(), &ctx, s.session_id(), s.token(), &written);
    ASSERT_TRUE(written);
    ASSERT_TRUE(stream->Write(KeyframeMessage(*seq_, 0, 10)));
    v1::ServerMessage attached;
    ASSERT_TRUE(stream->Read(&attached));  // the stream is on the session
    EXPECT_EQ(attached.status().keyframe_id(), 10u);
    ASSERT_TRUE(Close(s.session_id(), s.token(), /*discard=*/true).ok());
    // The stream ends once it sends into the closed session.
    for (int i = 0; i < 20 && stream->Write(WindowMessage(*seq_, 0, 0)); ++i) {
      std::this_thread::sleep_for(std::chrono::milliseconds(20));
    }
    v1::ServerMessage m;
    while (stream->Read(&m)) {
    }
    const grpc::Status end = stream->Finish();
    EXPECT_EQ(end.error_code(), grpc::StatusCode::NOT_FOUND) << end.error_message();
    EXPECT_NE(end.error_message().find("closed"), std::string::npos) << end.error_message();
  }
  EXPECT_REFUSED(Describe(s.session_id(), s.token()), grpc::StatusCode::NOT_FOUND);
  EXPECT_REFUSED(Download(s.session_id(), s.viewer_token()), grpc::StatusCode::NOT_FOUND);
  EXPECT_REFUSED(Subscribe(s.session_id(), s.viewer_token()), grpc::StatusCode::NOT_FOUND);
  EXPECT_REFUSED(Close(s.session_id(), s.token()), grpc::StatusCode::NOT_FOUND);
  EXPECT_REFUSED(RunTrack(stub_.get(), s.session_id(), s.token(), {}).status, grpc::StatusCode::NOT_FOUND);
}

}  // namespace
}  // namespace tandem::service
