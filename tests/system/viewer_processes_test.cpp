// tandem_viewer processes against a tandem_server process that publishes on
// DDS: a late viewer over gRPC and a late viewer over DDS (no server
// address) write the session's full mesh, compared with the server's
// one-shot download; a viewer following a live session writes OBJ every N
// seconds.
#include <signal.h>
#include <unistd.h>

#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <regex>
#include <thread>
#include <unordered_set>

#include <gtest/gtest.h>

#include "service_test_utils.h"
#include "system_test_utils.h"
#include "tandem/common/io.h"
#include "tandem/common/mesh.h"
#include "test_utils.h"

namespace tandem::system_testing {
namespace {

class ViewerProcessesTest : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = tandem::testing::MakeTempDir("viewer_processes_test");
    WriteSequence(dir_ + "/seq", 50, 2);
    // A domain and topic of this test process only: parallel ctest runs
    // (and other tests) publish elsewhere.
    domain_ = 1 + int(getpid() % 200);
    topic_ = "tandem/system_test_" + std::to_string(getpid());
    const std::string yaml = "depth_source: sensor\nlog_events: false\nmap:\n  device: cpu\n"
                             "dds:\n  enabled: true\n  domain_id: " + std::to_string(domain_) + "\n  topic: \"" +
                             topic_ + "\"\n  network_interface: 127.0.0.1\n";
    server_ = service::testing::LaunchServer(TANDEM_SERVER_EXE, dir_ + "/store", yaml);
    ASSERT_GT(server_.port, 0) << "tandem_server did not start: " << server_.Log();
    ASSERT_NE(server_.Log().find("publishing mesh blocks on DDS domain " + std::to_string(domain_)),
              std::string::npos) << server_.Log();
    stub_ = service::testing::Connect(server_.port);
  }
  void TearDown() override {
    stub_.reset();
    if (server_.pid > 0) {
      EXPECT_EQ(server_.Terminate(), 0) << server_.Log();
    }
    (void)tandem::RemoveTree(dir_);
  }
  std::string Address() const { return "127.0.0.1:" + std::to_string(server_.port); }

  ChildProcess Client(const std::string& name) {
    return ChildProcess::Spawn({TANDEM_CLIENT_EXE, "--server", Address(), "--dataset", dir_ + "/seq", "--send-depth",
                                "--quiet", "--rates-every", "0", "--session-file", dir_ + "/" + name + ".session"},
                               dir_ + "/" + name);
  }
  // Waits for the client's session file (written once the session is open).
  SessionFile WaitForSession(const std::string& name, ChildProcess* client) {
    const auto t0 = std::chrono::steady_clock::now();
    while (Seconds(t0) < 60) {
      SessionFile s = ReadSessionFile(dir_ + "/" + name + ".session");
      if (!s.viewer_token.empty()) return s;
      if (!client->Running()) break;
      std::this_thread::sleep_for(std::chrono::milliseconds(20));
    }
    ADD_FAILURE() << "no session file from " << name << "\n" << client->Logs();
    return {};
  }

  std::string dir_;
  int domain_ = 0;
  std::string topic_;
  service::testing::ServerProcess server_;
  std::unique_ptr<v1::Mapping::Stub> stub_;
};

// Vertices of `m` on the lattice `step`, as integer keys.
std::unordered_set<std::string> LatticeKeys(const TriangleMesh& m, double step) {
  std::unordered_set<std::string> keys;
  for (const auto& v : m.vertices) {
    keys.insert(std::to_string(std::llround(v.x() / step)) + "," + std::to_string(std::llround(v.y() / step)) + "," +
                std::to_string(std::llround(v.z() / step)));
  }
  return keys;
}

TEST_F(ViewerProcessesTest, LateViewersOverGrpcAndDdsWriteTheServersMesh) {
  ChildProcess client = Client("c");
  ASSERT_EQ(client.Wait(90), 0) << client.Logs();
  const SessionFile s = ReadSessionFile(dir_ + "/c.session");
  ASSERT_FALSE(s.viewer_token.empty());

  // What the server says the mesh is: its blocks (as a viewer sees them)
  // and its one-shot download.
  const service::testing::Snapshot snap = service::testing::TakeSnapshot(stub_.get(), s.session_id, s.viewer_token);
  ASSERT_TRUE(snap.status.ok()) << snap.status.error_message();
  ASSERT_GT(snap.blocks.size(), 20u);
  std::string error;
  const v1::MeshFile ply = DownloadMesh(stub_.get(), s, v1::DownloadMeshRequest::FORMAT_PLY, &error);
  ASSERT_FALSE(ply.data().empty()) << error;
  ASSERT_TRUE(WriteFile(dir_ + "/download.ply", ply.data()).ok());
  auto downloaded = ReadPly(dir_ + "/download.ply");
  ASSERT_TRUE(downloaded.ok()) << downloaded.status().ToString();
  ASSERT_GT(downloaded->triangles.size(), 1000u);
  const double step = ply.lattice_step();
  ASSERT_GT(step, 0.0);

  // Both viewers join now, after the session has its mesh; the DDS one
  // knows no server address at all.
  const std::string n = std::to_string(snap.blocks.size());
  const auto t0 = std::chrono::steady_clock::now();
  ChildProcess grpc_viewer = ChildProcess::Spawn(
      {TANDEM_VIEWER_EXE, "--server", Address(), "--session", s.session_id, "--token", s.viewer_token, "--out",
       dir_ + "/grpc.ply", "--exit-at-blocks", n, "--timeout", "60"},
      dir_ + "/grpc_viewer");
  ChildProcess dds_viewer = ChildProcess::Spawn(
      {TANDEM_VIEWER_EXE, "--dds", "--domain", std::to_string(domain_), "--topic", topic_, "--interface", "127.0.0.1",
       "--session", s.session_id, "--out", dir_ + "/dds.ply", "--exit-at-blocks", n, "--timeout", "60", "--quiet"},
      dir_ + "/dds_viewer");
  ASSERT_EQ(grpc_viewer.Wait(90), 0) << grpc_viewer.Logs();
  const double grpc_s = Seconds(t0);
  ASSERT_EQ(dds_viewer.Wait(90), 0) << dds_viewer.Logs();
  std::printf("late viewers: gRPC %.2f s, DDS %.2f s for %zu blocks\n", grpc_s, Seconds(t0), snap.blocks.size());
  // "wrote F: N blocks, T triangles, ..." with exactly the server's blocks.
  const std::regex wrote(R"(wrote \S+: (\d+) blocks, (\d+) triangles)");
  std::smatch gm, dm;
  const std::string gout = grpc_viewer.Out(), dout = dds_viewer.Out();
  ASSERT_TRUE(std::regex_search(gout, gm, wrote)) << gout;
  ASSERT_TRUE(std::regex_search(dout, dm, wrote)) << dout;
  EXPECT_EQ(std::stoul(gm[1]), snap.blocks.size());
  EXPECT_EQ(std::stoul(dm[1]), snap.blocks.size());
  // The gRPC viewer's snapshot ends at the download's generation.
  std::smatch sm;
  ASSERT_TRUE(std::regex_search(gout, sm, std::regex(R"(generation (\d+) \(snapshot, last\))"))) << gout;
  EXPECT_EQ(std::stoull(sm[1]), ply.generation()) << gout;

  auto via_grpc = ReadPly(dir_ + "/grpc.ply");
  auto via_dds = ReadPly(dir_ + "/dds.ply");
  ASSERT_TRUE(via_grpc.ok()) << via_grpc.status().ToString();
  ASSERT_TRUE(via_dds.ok()) << via_dds.status().ToString();
  // The same Draco blocks over both protocols: the same mesh, file for file.
  EXPECT_EQ(via_dds->vertices.size(), via_grpc->vertices.size());
  EXPECT_EQ(via_dds->triangles.size(), via_grpc->triangles.size());
  EXPECT_TRUE(ReadFile(dir_ + "/dds.ply").value() == ReadFile(dir_ + "/grpc.ply").value());
  // Against the server's download (full precision; the viewers' blocks are
  // Draco on the lattice `step`, which drops triangles that become
  // degenerate there and duplicates vertices on block borders).
  const double tris = double(downloaded->triangles.size());
  EXPECT_NEAR(double(via_grpc->triangles.size()), tris, 0.005 * tris);
  EXPECT_NEAR(via_grpc->SurfaceArea(), downloaded->SurfaceArea(), 0.005 * downloaded->SurfaceArea());
  const auto want = LatticeKeys(*downloaded, step);
  const auto got = LatticeKeys(*via_grpc, step);
  size_t missing = 0, extra = 0;
  for (const auto& k : want) missing += got.count(k) == 0;
  for (const auto& k : got) extra += want.count(k) == 0;
  // Download vertices rounded to the lattice vs Draco's quantisation: a
  // vertex exactly half-way can round the other way.
  EXPECT_LT(double(missing), 0.002 * double(want.size())) << missing << " of " << want.size();
  EXPECT_LT(double(extra), 0.002 * double(want.size())) << extra << " of " << got.size();
  std::printf("download %zu vertices / %zu triangles; viewers %zu / %zu; lattice keys missing %zu, extra %zu\n",
              downloaded->vertices.size(), downloaded->triangles.size(), via_grpc->vertices.size(),
              via_grpc->triangles.size(), missing, extra);
}

TEST_F(ViewerProcessesTest, ViewerFollowingALiveSessionWritesObjEveryNSeconds) {
  ChildProcess client = Client("live");
  const SessionFile s = WaitForSession("live", &client);
  ASSERT_FALSE(s.session_id.empty());
  const std::string obj = dir_ + "/live.obj";
  ChildProcess viewer = ChildProcess::Spawn({TANDEM_VIEWER_EXE, "--server", Address(), "--session", s.session_id,
                                             "--token", s.viewer_token, "--out", obj, "--obj", "--every", "0.5"},
                                            dir_ + "/viewer");
  ASSERT_EQ(client.Wait(90), 0) << client.Logs();
  std::string error;
  const v1::MeshFile final_mesh = DownloadMesh(stub_.get(), s, v1::DownloadMeshRequest::FORMAT_OBJ, &error);
  ASSERT_GT(final_mesh.triangles(), 1000u) << error;
  // The periodic writes catch up with the finished session's mesh.
  const auto t0 = std::chrono::steady_clock::now();
  ObjCounts now;
  while (Seconds(t0) < 30 && viewer.Running()) {
    now = CountObj(obj);
    if (std::abs(double(now.faces) - double(final_mesh.triangles())) < 0.005 * double(final_mesh.triangles())) break;
    std::this_thread::sleep_for(std::chrono::milliseconds(100));
  }
  EXPECT_NEAR(double(now.faces), double(final_mesh.triangles()), 0.005 * double(final_mesh.triangles()))
      << viewer.Logs();
  EXPECT_GT(now.vertices, 0u);
  // On SIGTERM the viewer writes once more and exits 0.
  viewer.Signal(SIGTERM);
  ASSERT_EQ(viewer.Wait(30), 0) << viewer.Logs();
  const ObjCounts last = CountObj(obj);
  EXPECT_NEAR(double(last.faces), double(final_mesh.triangles()), 0.005 * double(final_mesh.triangles()));
  const std::string out = viewer.Out();
  // "[  1.52s] wrote F (T triangles)" every 0.5 s: several writes while the
  // session grew, with growing meshes, at least 0.5 s apart (the viewer
  // prints when each write began; writing a big mesh takes a while).
  const std::regex periodic(R"(\[ *([0-9.]+)s\] wrote \S+ \((\d+) triangles\))");
  std::vector<std::pair<double, size_t>> writes;
  for (auto it = std::sregex_iterator(out.begin(), out.end(), periodic); it != std::sregex_iterator(); ++it) {
    writes.push_back({std::stod((*it)[1]), std::stoul((*it)[2])});
  }
  ASSERT_GE(writes.size(), 3u) << out;
  size_t grew = 0;
  for (size_t i = 1; i < writes.size(); ++i) {
    EXPECT_GE(writes[i].first - writes[i - 1].first, 0.45) << out;
    EXPECT_GE(writes[i].second, writes[i - 1].second) << out;
    grew += writes[i].second > writes[i - 1].second;
  }
  EXPECT_GE(grew, 1u) << out;
  EXPECT_NE(out.find("wrote " + obj + ": "), std::string::npos) << out;
  std::printf("%zu periodic writes (%zu growing), final OBJ %zu vertices / %zu faces, server %llu triangles\n",
              writes.size(), grew, last.vertices, last.faces,
              static_cast<unsigned long long>(final_mesh.triangles()));
}

}  // namespace
}  // namespace tandem::system_testing
