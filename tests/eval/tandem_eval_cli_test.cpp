// Runs the tandem_eval command as a child process: exit codes, error
// messages and the files it writes.
#include <sys/wait.h>

#include <cstdlib>
#include <fstream>
#include <sstream>

#include <gtest/gtest.h>

#include "tandem/common/io.h"
#include "tandem/common/mesh.h"
#include "test_utils.h"

namespace tandem {
namespace {

struct Result {
  int exit_code = -1;
  std::string output;  // stdout and stderr
};

Result RunCommand(const std::string& args) {
  const std::string out = ::tandem::testing::MakeTempDir("cli") + "/out.txt";
  const std::string cmd = std::string(TANDEM_EVAL_BINARY) + " " + args + " > " + out + " 2>&1";
  const int status = std::system(cmd.c_str());
  Result r;
  r.exit_code = WIFEXITED(status) ? WEXITSTATUS(status) : -1;
  std::ifstream in(out);
  std::stringstream ss;
  ss << in.rdbuf();
  r.output = ss.str();
  return r;
}

TEST(TandemEvalCli, BadUsageExitsWithTwoNamingTheProblem) {
  Result r = RunCommand("traj --ref /nonexistent/gt.txt --est /nonexistent/est.txt");
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_NE(r.output.find("--ref: no such file '/nonexistent/gt.txt'"), std::string::npos) << r.output;
  r = RunCommand("traj --bogus 1");
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_NE(r.output.find("--bogus"), std::string::npos) << r.output;
  r = RunCommand("traj --ref");
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_NE(r.output.find("--ref needs a value"), std::string::npos) << r.output;
  r = RunCommand("frobnicate");
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_NE(r.output.find("unknown command"), std::string::npos);
  r = RunCommand("mesh --gt /nonexistent.ply");
  EXPECT_EQ(r.exit_code, 2);
  r = RunCommand("depth --gt-dir /nonexistent --pred-dir /tmp");
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_NE(r.output.find("--gt-dir: no such directory"), std::string::npos) << r.output;
  EXPECT_EQ(RunCommand("").exit_code, 2);
  EXPECT_EQ(RunCommand("--help").exit_code, 0);
}

TEST(TandemEvalCli, TrajectoryWithJsonAndPlot) {
  TANDEM_REQUIRE_SHARED(gt, "trajectories/freiburg1_xyz-groundtruth.txt");
  TANDEM_REQUIRE_SHARED(est, "trajectories/freiburg1_xyz-ORB_kf_mono.txt");
  const std::string dir = ::tandem::testing::MakeTempDir("cli_traj");
  Result r = RunCommand("traj --ref " + gt + " --est " + est + " --align sim3 --json " + dir + "/r.json --plot " + dir +
                 "/p.png");
  ASSERT_EQ(r.exit_code, 0) << r.output;
  EXPECT_NE(r.output.find("matched 32"), std::string::npos) << r.output;
  auto json = ReadFile(dir + "/r.json");
  ASSERT_TRUE(json.ok());
  EXPECT_NE(json->find("\"rmse_m\": 0.00975"), std::string::npos) << *json;
  auto png = ReadPngRgb(dir + "/p.png");
  ASSERT_TRUE(png.ok());
  EXPECT_EQ(png->width(), 1000);

  r = RunCommand("traj --ref " + gt + " --est " + est + " --align affine");
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_NE(r.output.find("--align"), std::string::npos);
  r = RunCommand("traj --ref " + gt + " --est " + est + " --max-diff abc");
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_NE(r.output.find("--max-diff expects a number"), std::string::npos);
}

TEST(TandemEvalCli, DepthAndMesh) {
  const std::string dir = ::tandem::testing::MakeTempDir("cli_dm");
  ASSERT_EQ(std::system(("mkdir -p " + dir + "/gt " + dir + "/pred").c_str()), 0);
  DepthMap gt(8, 8, 1.0f), pred(8, 8, 0.5f);
  ASSERT_TRUE(WriteDepthPng(dir + "/gt/000000.png", gt, 5000).ok());
  ASSERT_TRUE(WriteDepthPng(dir + "/pred/000000.png", pred, 5000).ok());
  Result r = RunCommand("depth --gt-dir " + dir + "/gt --pred-dir " + dir + "/pred --median-scale --json " + dir + "/d.json");
  ASSERT_EQ(r.exit_code, 0) << r.output;
  auto json = ReadFile(dir + "/d.json");
  ASSERT_TRUE(json.ok());
  EXPECT_NE(json->find("\"scale\": 2"), std::string::npos) << *json;
  EXPECT_NE(json->find("\"a3\": 1"), std::string::npos) << *json;

  TriangleMesh m;
  m.vertices = {{0, 0, 0}, {1, 0, 0}, {0, 1, 0}, {1, 1, 0}};
  m.triangles = {{0, 1, 3}, {0, 3, 2}};
  ASSERT_TRUE(WritePly(dir + "/m.ply", m).ok());
  r = RunCommand("mesh --gt " + dir + "/m.ply --pred " + dir + "/m.ply --json " + dir + "/m.json");
  ASSERT_EQ(r.exit_code, 0) << r.output;
  auto mj = ReadFile(dir + "/m.json");
  ASSERT_TRUE(mj.ok());
  EXPECT_NE(mj->find("\"completion_ratio\": 1"), std::string::npos) << *mj;
  // Observed-only completion: a camera 1 m above the unit square sees it; the
  // GT also has a far square nobody saw, missing from the prediction.
  TriangleMesh gt_mesh = m;
  TriangleMesh far = m;
  for (auto& v : far.vertices) v.x() += 5.0f;
  gt_mesh.Append(far);
  ASSERT_TRUE(WritePly(dir + "/gt.ply", gt_mesh).ok());
  const std::string seq = dir + "/seq";
  ASSERT_EQ(std::system(("mkdir -p " + seq + "/depth").c_str()), 0);
  ASSERT_TRUE(WriteFile(seq + "/sequence.yaml",
                        "fx: 100\nfy: 100\ncx: 49.5\ncy: 49.5\nwidth: 100\nheight: 100\ndepth_scale: 5000\n")
                  .ok());
  // T_world_cam: at (0.5, 0.5, 1), camera z down (a half turn about x: q = (x=1, w=0)).
  ASSERT_TRUE(WriteFile(seq + "/groundtruth.txt", "0.0 0.5 0.5 1.0 1 0 0 0\n").ok());
  ASSERT_TRUE(WriteDepthPng(seq + "/depth/000000.png", DepthMap(100, 100, 1.0f), 5000).ok());
  r = RunCommand("mesh --gt " + dir + "/gt.ply --pred " + dir + "/m.ply --json " + dir + "/all.json");
  ASSERT_EQ(r.exit_code, 0) << r.output;
  EXPECT_NE(ReadFile(dir + "/all.json")->find("\"completion_ratio\": 0.5"), std::string::npos);
  r = RunCommand("mesh --gt " + dir + "/gt.ply --pred " + dir + "/m.ply --sequence " + seq + " --json " + dir +
                 "/seen.json");
  ASSERT_EQ(r.exit_code, 0) << r.output;
  auto seen = ReadFile(dir + "/seen.json");
  EXPECT_NE(seen->find("\"completion_ratio\": 1"), std::string::npos) << *seen;
  EXPECT_NE(seen->find("\"observed_only\": true"), std::string::npos) << *seen;

  r = RunCommand("mesh --gt " + dir + "/m.ply --pred " + dir + "/m.ply --sequence " + dir + "/nothing");
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_NE(r.output.find("--sequence: no such directory"), std::string::npos) << r.output;
}

}  // namespace
}  // namespace tandem
