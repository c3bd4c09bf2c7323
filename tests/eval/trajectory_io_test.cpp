#include "tandem/eval/trajectory_io.h"

#include <gtest/gtest.h>

#include "test_utils.h"

namespace tandem::eval {
namespace {

std::string WriteTemp(const std::string& name, const std::string& contents) {
  const std::string path = ::tandem::testing::MakeTempDir("trajectory_io") + "/" + name;
  EXPECT_TRUE(WriteFile(path, contents).ok());
  return path;
}

TEST(ReadTrajectory, DetectsTum) {
  const std::string path = WriteTemp("a.txt", "# comment\n1.5 1 2 3 0 0 0 1\n2.5 4 5 6 0 0 1 0\n");
  auto t = ReadTrajectory(path);
  ASSERT_TRUE(t.ok()) << t.status().ToString();
  EXPECT_EQ(t->format, TrajectoryFormat::kTum);
  EXPECT_TRUE(t->has_timestamps);
  ASSERT_EQ(t->poses.size(), 2u);
  EXPECT_DOUBLE_EQ(t->poses[1].timestamp, 2.5);
  EXPECT_EQ(t->poses[1].T_world_cam.translation(), Vec3(4, 5, 6));
}

TEST(ReadTrajectory, ReadsEurocCsvWithWFirstQuaternionAndNanoseconds) {
  const std::string path = WriteTemp("gt.csv",
                                     "#timestamp, p_x, p_y, p_z, q_w, q_x, q_y, q_z, v_x\n"
                                     "1403715524907143168,0.5,2.0,0.9,0.0,1.0,0.0,0.0,0.1\n");
  auto t = ReadTrajectory(path);
  ASSERT_TRUE(t.ok()) << t.status().ToString();
  EXPECT_EQ(t->format, TrajectoryFormat::kEurocCsv);
  ASSERT_EQ(t->poses.size(), 1u);
  EXPECT_NEAR(t->poses[0].timestamp, 1403715524.907143168, 1e-6);
  EXPECT_EQ(t->poses[0].T_world_cam.translation(), Vec3(0.5, 2.0, 0.9));
  // w = 0, x = 1: a half turn about x.
  EXPECT_NEAR(std::abs(t->poses[0].T_world_cam.quaternion().x()), 1.0, 1e-12);
}

TEST(ReadTrajectory, ReadsKittiWithFrameIndexStamps) {
  const std::string path = WriteTemp("k.txt",
                                     "1 0 0 0 0 1 0 0 0 0 1 0\n"
                                     "1 0 0 1.5 0 1 0 -2 0 0 1 3\n");
  auto t = ReadTrajectory(path);
  ASSERT_TRUE(t.ok()) << t.status().ToString();
  EXPECT_EQ(t->format, TrajectoryFormat::kKitti);
  EXPECT_FALSE(t->has_timestamps);
  ASSERT_EQ(t->poses.size(), 2u);
  EXPECT_DOUBLE_EQ(t->poses[1].timestamp, 1.0);
  EXPECT_EQ(t->poses[1].T_world_cam.translation(), Vec3(1.5, -2, 3));
}

TEST(ReadTrajectory, ErrorsNameFileAndLine) {
  const std::string path = WriteTemp("bad.txt", "1 2 3 0 0 0 1 0\n1 2 3 x 0 0 0 1\n");
  auto t = ReadTrajectory(path);
  ASSERT_FALSE(t.ok());
  EXPECT_NE(t.status().message().find(path + ":2"), std::string::npos) << t.status().message();
  auto missing = ReadTrajectory("/nonexistent/traj.txt");
  ASSERT_FALSE(missing.ok());
  EXPECT_EQ(missing.status().code(), StatusCode::kNotFound);
  const std::string seven = WriteTemp("seven.txt", "1 2 3 4 5 6 7\n");
  EXPECT_FALSE(ReadTrajectory(seven).ok());
  EXPECT_FALSE(ReadTrajectory(WriteTemp("empty.txt", "# nothing\n")).ok());
}

TEST(ReadTrajectory, SharedEurocAndKittiFiles) {
  TANDEM_REQUIRE_SHARED(csv, "trajectories/V102_groundtruth.csv");
  TANDEM_REQUIRE_SHARED(kitti, "trajectories/KITTI_00_gt.txt");
  auto euroc = ReadTrajectory(csv);
  ASSERT_TRUE(euroc.ok()) << euroc.status().ToString();
  EXPECT_EQ(euroc->poses.size(), 16702u);
  auto k = ReadTrajectory(kitti);
  ASSERT_TRUE(k.ok()) << k.status().ToString();
  EXPECT_EQ(k->format, TrajectoryFormat::kKitti);
  EXPECT_EQ(k->poses.size(), 4541u);
}

}  // namespace
}  // namespace tandem::eval
