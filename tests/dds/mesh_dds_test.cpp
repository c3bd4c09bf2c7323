// server/dds over real Cyclone DDS on the loopback interface: late-joining
// readers in this process and in another process (tandem_viewer) get the
// whole current mesh; disposed blocks disappear; a writer going away leaves
// the readers' blocks in place.
#include "tandem/dds/mesh_dds.h"

#include <sys/wait.h>
#include <unistd.h>

#include <chrono>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <map>
#include <sstream>
#include <thread>
#include <tuple>

#include <gtest/gtest.h>

#include "tandem/common/io.h"
#include "tandem/common/mesh.h"
#include "tandem/mesh/mesh_codec.h"
#include "test_utils.h"

namespace tandem::dds {
namespace {

constexpr double kStep = 0.01 / 256;

// Each test process gets its own topic (tests run in parallel).
DdsOptions TestOptions() {
  DdsOptions o;
  o.domain_id = 100 + int(getpid() % 100);
  o.topic = "tandem/test_mesh_" + std::to_string(getpid());
  o.network_interface = "127.0.0.1";
  return o;
}

// A block's mesh: `n` small triangles inside block (x, y, z) of 8 cm.
std::shared_ptr<const std::string> BlockBytes(int x, int y, int z, int n) {
  TriangleMesh m;
  for (int i = 0; i < n; ++i) {
    const Eigen::Vector3f o(0.08f * x + 0.005f * (i % 10), 0.08f * y + 0.005f * (i / 10), 0.08f * z);
    const int b = int(m.vertices.size());
    m.vertices.push_back(o);
    m.vertices.push_back(o + Eigen::Vector3f(0.004f, 0, 0));
    m.vertices.push_back(o + Eigen::Vector3f(0, 0.004f, 0.001f));
    for (int k = 0; k < 3; ++k) m.colors.push_back({uint8_t(10 * x), uint8_t(10 * y), 200});
    m.triangles.emplace_back(b, b + 1, b + 2);
  }
  mesh::MeshCodecOptions codec;
  codec.step = kStep;
  auto bytes = mesh::EncodeMesh(m, codec);
  EXPECT_TRUE(bytes.ok()) << bytes.status().ToString();
  return std::make_shared<const std::string>(bytes.ok() ? *bytes : "");
}

std::vector<MeshPublisher::Block> MakeBlocks(int count, uint64_t version, int triangles_per_block) {
  std::vector<MeshPublisher::Block> blocks;
  for (int i = 0; i < count; ++i) {
    const int x = i % 10, y = (i / 10) % 10, z = i / 100;
    blocks.push_back({x, y, z, version, BlockBytes(x, y, z, triangles_per_block)});
  }
  return blocks;
}

double Seconds(std::chrono::steady_clock::time_point t0) {
  return std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
}

TEST(MeshDdsTest, OptionsAreValidated) {
  DdsOptions o;
  EXPECT_TRUE(o.Validate().ok());
  o.domain_id = 231;
  EXPECT_NE(o.Validate().message().find("domain_id"), std::string::npos);
  o = DdsOptions{};
  o.topic = "bad topic";
  EXPECT_NE(o.Validate().message().find("dds.topic"), std::string::npos);
  o = DdsOptions{};
  o.network_interface = "127.0.0.1";
  EXPECT_NE(CycloneConfigXml(o).find("<NetworkInterface address=\"127.0.0.1\"/>"), std::string::npos);
  EXPECT_NE(CycloneConfigXml(o).find("<AllowMulticast>false</AllowMulticast>"), std::string::npos);
}

TEST(MeshDdsTest, LateJoinerInProcessGetsFullMeshAndDisposedBlocksDisappear) {
  const DdsOptions o = TestOptions();
  auto pub = MeshPublisher::Create(o);
  ASSERT_TRUE(pub.ok()) << pub.status().ToString();
  const auto blocks = MakeBlocks(300, 5, 20);
  size_t bytes = 0;
  for (const auto& b : blocks) bytes += b.draco->size();
  ASSERT_TRUE((*pub)->Publish("aaaa", kStep, 5, blocks).ok());
  ASSERT_TRUE((*pub)->Publish("bbbb", kStep, 2, MakeBlocks(7, 2, 3)).ok());  // another session, filtered out

  // A reader created after all writes: it gets every block of its session.
  const auto t0 = std::chrono::steady_clock::now();
  auto sub = MeshSubscriber::Create(o, "aaaa");
  ASSERT_TRUE(sub.ok()) << sub.status().ToString();
  ASSERT_TRUE((*sub)->WaitFor([](size_t n) { return n >= 300; }, 20.0)) << (*sub)->num_blocks();
  const double late_join_s = Seconds(t0);
  std::printf("late join (in process): %zu blocks, %zu bytes in %.3f s\n", (*sub)->num_blocks(), bytes, late_join_s);
  std::map<std::tuple<int, int, int>, std::string> got;
  for (const MeshBlockSample& b : (*sub)->Blocks()) {
    EXPECT_EQ(b.session_id, "aaaa");
    EXPECT_EQ(b.version, 5u);
    EXPECT_DOUBLE_EQ(b.lattice_step, kStep);
    got[{b.x, b.y, b.z}] = *b.draco;
  }
  ASSERT_EQ(got.size(), 300u);
  for (const auto& b : blocks) EXPECT_EQ(got[std::make_tuple(b.x, b.y, b.z)], *b.draco);

  // Deleting 40 blocks (empty bytes) disposes them; updating 10 replaces them.
  std::vector<MeshPublisher::Block> change;
  for (int i = 0; i < 40; ++i) change.push_back({blocks[i].x, blocks[i].y, blocks[i].z, 6, nullptr});
  for (int i = 40; i < 50; ++i) change.push_back({blocks[i].x, blocks[i].y, blocks[i].z, 6, BlockBytes(0, 0, 9, 5)});
  ASSERT_TRUE((*pub)->Publish("aaaa", kStep, 6, change).ok());
  EXPECT_TRUE((*sub)->WaitFor([](size_t n) { return n == 260; }, 10.0)) << (*sub)->num_blocks();
  auto version_of_45 = [&] {
    for (const MeshBlockSample& b : (*sub)->Blocks()) {
      if (b.x == blocks[45].x && b.y == blocks[45].y && b.z == blocks[45].z) return b.version;
    }
    return uint64_t(0);
  };
  const auto t1 = std::chrono::steady_clock::now();
  while (version_of_45() != 6 && Seconds(t1) < 10) std::this_thread::sleep_for(std::chrono::milliseconds(10));
  EXPECT_EQ(version_of_45(), 6u);
  EXPECT_EQ((*pub)->stats().disposed, 40u);
  EXPECT_EQ((*pub)->stats().live_instances, 267u);

  // A second late reader sees the mesh as it is now.
  auto sub2 = MeshSubscriber::Create(o, "aaaa");
  ASSERT_TRUE(sub2.ok());
  EXPECT_TRUE((*sub2)->WaitFor([](size_t n) { return n >= 260; }, 20.0));
  std::this_thread::sleep_for(std::chrono::milliseconds(300));
  EXPECT_EQ((*sub2)->num_blocks(), 260u);

  // The writer leaving (server exit) does not delete the readers' blocks.
  pub->reset();
  std::this_thread::sleep_for(std::chrono::milliseconds(500));
  EXPECT_EQ((*sub)->num_blocks(), 260u);
  EXPECT_EQ((*sub2)->num_blocks(), 260u);
}

// Runs tandem_viewer --dds (another process) and returns its exit status;
// its stdout goes to `log`.
int RunViewer(const DdsOptions& o, const std::string& session, const std::string& out, const std::string& log,
              std::vector<std::string> extra) {
  std::vector<std::string> args = {TANDEM_VIEWER_EXE, "--dds", "--domain", std::to_string(o.domain_id), "--topic",
                                   o.topic, "--interface", o.network_interface, "--session", session, "--out", out,
                                   "--quiet"};
  args.insert(args.end(), extra.begin(), extra.end());
  std::fflush(stdout);
  pid_t pid = fork();
  if (pid == 0) {
    FILE* f = std::freopen(log.c_str(), "w", stdout);
    (void)f;
    std::vector<char*> argv;
    for (auto& a : args) argv.push_back(a.data());
    argv.push_back(nullptr);
    execv(argv[0], argv.data());
    _exit(127);
  }
  int status = 0;
  waitpid(pid, &status, 0);
  return WIFEXITED(status) ? WEXITSTATUS(status) : -1;
}

TEST(MeshDdsTest, LateJoinerInAnotherProcessGetsFullMeshWithoutDisposedBlocks) {
  const DdsOptions o = TestOptions();
  const std::string dir = tandem::testing::MakeTempDir("mesh_dds_test");
  auto pub = MeshPublisher::Create(o);
  ASSERT_TRUE(pub.ok()) << pub.status().ToString();
  const auto blocks = MakeBlocks(120, 3, 10);
  ASSERT_TRUE((*pub)->Publish("cafe", kStep, 3, blocks).ok());

  const auto t0 = std::chrono::steady_clock::now();
  EXPECT_EQ(RunViewer(o, "cafe", dir + "/a.ply", dir + "/a.log", {"--exit-at-blocks", "120", "--timeout", "30"}), 0);
  std::printf("late join (other process, incl. process start): 120 blocks in %.3f s\n", Seconds(t0));
  auto a = ReadPly(dir + "/a.ply");
  ASSERT_TRUE(a.ok()) << a.status().ToString();
  EXPECT_EQ(a->triangles.size(), 1200u);

  std::vector<MeshPublisher::Block> del;
  for (int i = 0; i < 30; ++i) del.push_back({blocks[i].x, blocks[i].y, blocks[i].z, 4, nullptr});
  ASSERT_TRUE((*pub)->Publish("cafe", kStep, 4, del).ok());
  // No --exit-at-blocks: it holds what it gets for 2 s, then writes.
  EXPECT_EQ(RunViewer(o, "cafe", dir + "/b.ply", dir + "/b.log", {"--timeout", "2.5"}), 0);
  auto b = ReadPly(dir + "/b.ply");
  ASSERT_TRUE(b.ok()) << b.status().ToString();
  EXPECT_EQ(b->triangles.size(), 900u);
  auto log = ReadFile(dir + "/b.log");
  ASSERT_TRUE(log.ok());
  EXPECT_NE(log->find("90 blocks"), std::string::npos) << *log;
  (void)tandem::RemoveTree(dir);
}

}  // namespace
}  // namespace tandem::dds
