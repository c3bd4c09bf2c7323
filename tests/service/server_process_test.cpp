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
#include "test_utils.h"

namespace tandem::service {
namespace {

using namespace testing;

struct Process {
  pid_t pid = -1;
  int port = 0;
};

// Starts tandem_server and reads the port it prints.
Process Launch(const std::string& store) {
  int out[2];
  EXPECT_EQ(pipe(out), 0);
  Process p;
  p.pid = fork();
  if (p.pid == 0) {
    dup2(out[1], STDOUT_FILENO);
    close(out[0]);
    close(out[1]);
    const std::string config = std::string(TANDEM_SOURCE_DIR) + "/configs/server/server.yaml";
    // The test streams sensor depth (the preset's default source is CVA-MVSNet).
    execl(TANDEM_SERVER_EXE, TANDEM_SERVER_EXE, "--listen", "127.0.0.1:0", "--store", store.c_str(), "--config",
          config.c_str(), "--depth-source", "sensor", static_cast<char*>(nullptr));
    _exit(127);
  }
  close(out[1]);
  FILE* f = fdopen(out[0], "r");
  char line[256];
  while (f && std::fgets(line, sizeof line, f)) {
    if (std::sscanf(line, "tandem_server: serving on port %d", &p.port) == 1) break;
  }
  if (f) std::fclose(f);
  return p;
}

int Terminate(const Process& p) {
  kill(p.pid, SIGTERM);
  int status = 0;
  waitpid(p.pid, &status, 0);
  return WIFEXITED(status) ? WEXITSTATUS(status) : -1;
}

TEST(ServerProcessTest, SigtermSavesAndARestartedServerServesTheSameMesh) {
  const std::string store = tandem::testing::MakeTempDir("server_process_test");
  const Sequence seq = MakeSequence(91, 5);

  Process first = Launch(store);
  ASSERT_GT(first.port, 0) << "tandem_server did not start";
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
  EXPECT_EQ(Terminate(first), 0);

  Process second = Launch(store);
  ASSERT_GT(second.port, 0);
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
  EXPECT_EQ(Terminate(second), 0);
  std::filesystem::remove_all(store);
}

}  // namespace
}  // namespace tandem::service
