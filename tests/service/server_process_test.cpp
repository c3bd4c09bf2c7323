// The tandem_server executable as a separate process: a session, SIGTERM
// (which saves it), a restart on the same store, LoadSession, and the same
// mesh served again.
#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cstdio>
#include <cstring>
#include <filesystem>

#include <gtest/gtest.h>

#include "service_test_utils.h"
#include "tandem/common/io.h"
#include "test_utils.h"

namespace tandem::service {
namespace {

using namespace testing;

// Starts tandem_server with the repository's preset; the test streams sensor
// depth (the preset's default source is CVA-MVSNet).
ServerProcess Launch(const std::string& store) {
  return LaunchServer(TANDEM_SERVER_EXE, store, "",
                      {"--config", std::string(TANDEM_SOURCE_DIR) + "/configs/server/server.yaml",
                       "--depth-source", "sensor"});
}

TEST(ServerProcessTest, SigtermSavesAndARestartedServerServesTheSameMesh) {
  const std::string store = tandem::testing::MakeTempDir("server_process_test");
  const Sequence seq = MakeSequence(91, 5);

  ServerProcess first = Launch(store);
  ASSERT_GT(first.port, 0) << "tandem_server did not start: " << first.Log();
  auto stub = Connect(first.port);
  v1::OpenSessionResponse s;
  {
    grpc::ClientContext ctx;
    v1::OpenSessionRequest req;
    *req.mutable_camera() = CameraProto(seq.camera);
    ASSERT_TRUE(stub->OpenSession(&ctx, req, &s).ok());
  }
  const TrackResult r = RunTrack(stub.get(), s.session_id(), s.token(), SessionMessages(seq), /*paced=*/true);
  ASSERT_TRUE(r.status.ok()) << r.status.error_message();
  const Snapshot before = TakeSnapshot(stub.get(), s.session_id(), s.viewer_token());
  ASSERT_TRUE(before.status.ok());
  ASSERT_GT(before.blocks.size(), 100u);
  stub.reset();
  EXPECT_EQ(first.Terminate(), 0) << first.Log();

  ServerProcess second = Launch(store);
  ASSERT_GT(second.port, 0) << second.Log();
  stub = Connect(second.port);
  {  // Listed as saved; not usable until loaded.
    grpc::ClientContext ctx;
    v1::ListSessionsResponse list;
    ASSERT_TRUE(stub->ListSessions(&ctx, {}, &list).ok());
    ASSERT_EQ(list.sessions_size(), 1);
    EXPECT_EQ(list.sessions(0).state(), v1::SessionInfo::STATE_SAVED);
  }
  v1::OpenSessionResponse loaded;
  {
    grpc::ClientContext ctx;
    SetToken(&ctx, s.token());
    v1::LoadSessionRequest req;
    req.set_session_id(s.session_id());
    grpc::Status st = stub->LoadSession(&ctx, req, &loaded);
    ASSERT_TRUE(st.ok()) << st.error_message();
  }
  EXPECT_EQ(loaded.session_id(), s.session_id());
  EXPECT_EQ(loaded.acknowledged_keyframes_size(), 5);
  const Snapshot after = TakeSnapshot(stub.get(), s.session_id(), loaded.viewer_token());
  ASSERT_TRUE(after.status.ok());
  EXPECT_EQ(after.blocks.size(), before.blocks.size());
  EXPECT_TRUE(after.blocks == before.blocks) << "the reloaded mesh differs";
  // The old viewer token no longer works; the session goes on tracking.
  EXPECT_EQ(TakeSnapshot(stub.get(), s.session_id(), s.viewer_token()).status.error_code(),
            grpc::StatusCode::PERMISSION_DENIED);
  EXPECT_TRUE(RunTrack(stub.get(), s.session_id(), loaded.token(), {WindowMessage(seq, 2, 4)}).status.ok());
  stub.reset();
  EXPECT_EQ(second.Terminate(), 0) << second.Log();
  (void)tandem::RemoveTree(store);
}

}  // namespace
}  // namespace tandem::service
