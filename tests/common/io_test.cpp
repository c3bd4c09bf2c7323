#include "tandem/common/io.h"

#include <filesystem>
#include <fstream>

#include <gtest/gtest.h>

#include "test_utils.h"

namespace tandem {
namespace {

TEST(IoTest, PngRoundTrips) {
  const std::string dir = testing::MakeTempDir("io_test");
  ImageU8 g(7, 5);
  ImageRgb c(7, 5);
  ImageU16 w(7, 5);
  for (int i = 0; i < 35; ++i) {
    g.data()[i] = uint8_t(i * 7);
    c.data()[i] = Rgb8{uint8_t(i), uint8_t(255 - i), uint8_t(i * 3)};
    w.data()[i] = uint16_t(i * 1871);
  }
  ASSERT_TRUE(WritePng(dir + "/g.png", g).ok());
  ASSERT_TRUE(WritePng(dir + "/c.png", c).ok());
  ASSERT_TRUE(WritePng(dir + "/w.png", w).ok());
  auto g2 = ReadPngGray(dir + "/g.png");
  auto c2 = ReadPngRgb(dir + "/c.png");
  auto w2 = ReadPng16(dir + "/w.png");
  ASSERT_TRUE(g2.ok() && c2.ok() && w2.ok());
  EXPECT_EQ(g2->pixels(), g.pixels());
  EXPECT_EQ(w2->pixels(), w.pixels());
  for (int i = 0; i < 35; ++i) {
    EXPECT_EQ(c2->data()[i].r, c.data()[i].r);
    EXPECT_EQ(c2->data()[i].b, c.data()[i].b);
  }
  // Reading colour as grey applies BT.601 luma.
  auto cg = ReadPngGray(dir + "/c.png");
  ASSERT_TRUE(cg.ok());
  EXPECT_EQ(cg->data()[0], uint8_t(0.587f * 255 + 0.5f));
  // 16-bit where 8-bit is expected is a clear error.
  auto wrong = ReadPngRgb(dir + "/w.png");
  EXPECT_FALSE(wrong.ok());
  EXPECT_NE(wrong.status().message().find("16-bit"), std::string::npos);
}

TEST(IoTest, DepthPngScaleAndInvalid) {
  const std::string dir = testing::MakeTempDir("io_test");
  DepthMap d(4, 1);
  d(0, 0) = 1.2345f;
  d(1, 0) = 0.0f;                 // invalid stays invalid
  d(2, 0) = 20.0f;                // beyond 13.1 m at scale 5000
  d(3, 0) = std::nanf("");
  size_t clipped = 0;
  ASSERT_TRUE(WriteDepthPng(dir + "/d.png", d, 5000.0, &clipped).ok());
  EXPECT_EQ(clipped, 1u);
  auto back = ReadDepthPng(dir + "/d.png", 5000.0);
  ASSERT_TRUE(back.ok());
  EXPECT_NEAR((*back)(0, 0), 1.2345f, 1e-4);
  EXPECT_EQ((*back)(1, 0), 0.0f);
  EXPECT_EQ((*back)(2, 0), 0.0f);
  EXPECT_EQ((*back)(3, 0), 0.0f);
  EXPECT_FALSE(ReadDepthPng(dir + "/d.png", 0.0).ok());
}

TEST(IoTest, BadFilesGiveClearErrors) {
  const std::string dir = testing::MakeTempDir("io_test");
  auto missing = ReadPngGray(dir + "/nope.png");
  EXPECT_EQ(missing.status().code(), StatusCode::kNotFound);
  EXPECT_NE(missing.status().message().find("nope.png"), std::string::npos);
  ASSERT_TRUE(WriteFile(dir + "/junk.png", "definitely not a png").ok());
  EXPECT_EQ(ReadPngGray(dir + "/junk.png").status().code(), StatusCode::kDataLoss);
  // A truncated PNG: the header survives, the data does not.
  ImageU8 g(64, 64, 9);
  ASSERT_TRUE(WritePng(dir + "/t.png", g).ok());
  auto bytes = ReadFile(dir + "/t.png");
  ASSERT_TRUE(bytes.ok());
  ASSERT_TRUE(WriteFile(dir + "/t.png", bytes->substr(0, 60)).ok());
  auto trunc = ReadPngGray(dir + "/t.png");
  EXPECT_EQ(trunc.status().code(), StatusCode::kDataLoss) << trunc.status().ToString();
}

TEST(IoTest, TumTrajectoryRoundTripAndErrors) {
  const std::string dir = testing::MakeTempDir("io_test");
  Trajectory t;
  t.push_back({1.5, SE3(Eigen::Quaterniond(Eigen::AngleAxisd(0.3, Vec3::UnitY())), Vec3(1, 2, 3))});
  t.push_back({1.6, SE3(Eigen::Quaterniond::Identity(), Vec3(-1, 0, 0.25))});
  ASSERT_TRUE(WriteTumTrajectory(dir + "/t.txt", t).ok());
  auto back = ReadTumTrajectory(dir + "/t.txt");
  ASSERT_TRUE(back.ok());
  ASSERT_EQ(back->size(), 2u);
  EXPECT_DOUBLE_EQ((*back)[0].timestamp, 1.5);
  EXPECT_LT(((*back)[0].T_world_cam.matrix() - t[0].T_world_cam.matrix()).norm(), 1e-8);

  ASSERT_TRUE(WriteFile(dir + "/bad.txt", "# header\n1 2 3 4 0 0 0 1\n2 2 3\n").ok());
  auto bad = ReadTumTrajectory(dir + "/bad.txt");
  ASSERT_FALSE(bad.ok());
  EXPECT_NE(bad.status().message().find("bad.txt:3"), std::string::npos) << bad.status().message();
  ASSERT_TRUE(WriteFile(dir + "/q.txt", "1 2 3 4 0 0 0 3\n").ok());
  EXPECT_NE(ReadTumTrajectory(dir + "/q.txt").status().message().find("quaternion"), std::string::npos);
}

TEST(IoTest, ReadsSharedTumFiles) {
  TANDEM_REQUIRE_SHARED(path, "trajectories/freiburg1_xyz-groundtruth.txt");
  auto t = ReadTumTrajectory(path);
  ASSERT_TRUE(t.ok()) << t.status().ToString();
  EXPECT_GT(t->size(), 1000u);
  TANDEM_REQUIRE_SHARED(orb, "trajectories/freiburg1_xyz-ORB_kf_mono.txt");
  auto o = ReadTumTrajectory(orb);
  ASSERT_TRUE(o.ok()) << o.status().ToString();
  EXPECT_GT(o->size(), 30u);
}

}  // namespace
}  // namespace tandem

namespace tandem {
namespace {
TEST(IoTest, Crc32KnownAnswer) {
  // The standard check value of CRC-32/IEEE.
  EXPECT_EQ(Crc32("123456789", 9), 0xCBF43926u);
  const uint32_t part = Crc32("12345", 5);
  EXPECT_EQ(Crc32("6789", 4, part), 0xCBF43926u);
}
TEST(IoTest, RemoveTreeRemovesATreeButNotWhatItsLinksPointAt) {
  namespace fs = std::filesystem;
  const std::string root = testing::MakeTempDir("io-remove");
  const std::string tree = root + "/tree", outside = root + "/outside";
  fs::create_directories(tree + "/a/b/c");
  fs::create_directories(outside);
  std::ofstream(tree + "/a/b/c/file") << "x";
  std::ofstream(tree + "/top") << "y";
  std::ofstream(outside + "/keep") << "z";
  fs::create_directory_symlink(outside, tree + "/a/link");
  ASSERT_TRUE(fs::exists(tree + "/a/link/keep"));

  EXPECT_TRUE(RemoveTree(tree).ok());
  EXPECT_FALSE(fs::exists(tree));
  EXPECT_TRUE(fs::exists(outside + "/keep"));  // the link went, not its target

  EXPECT_TRUE(RemoveTree(tree).ok());  // nothing left to remove
  EXPECT_TRUE(RemoveTree(outside + "/keep").ok());  // a plain file
  EXPECT_FALSE(fs::exists(outside + "/keep"));
  EXPECT_EQ(RemoveTree("").code(), StatusCode::kInvalidArgument);
  EXPECT_TRUE(RemoveTree(root).ok());
  EXPECT_FALSE(fs::exists(root));
}

}  // namespace
}  // namespace tandem
