#include "tandem/common/config.h"

#include <gtest/gtest.h>

namespace tandem {
namespace {

TEST(ConfigTest, ReadsValuesAndSections) {
  auto cfg = ConfigReader::FromString("voxel_size_m: 0.02\nname: room\nmesh: true\nscene:\n  objects: 7\n  size: [1, 2, 3]\n",
                                      "test.yaml");
  ASSERT_TRUE(cfg.ok());
  double voxel = 0.01;
  std::string name;
  bool mesh = false;
  int objects = 0;
  std::vector<double> size;
  int untouched = 42;
  ASSERT_TRUE(cfg->Get("voxel_size_m", &voxel, 1e-4, 1.0).ok());
  ASSERT_TRUE(cfg->Get("name", &name).ok());
  ASSERT_TRUE(cfg->Get("mesh", &mesh).ok());
  ASSERT_TRUE(cfg->Get("absent", &untouched, 0, 100).ok());
  ConfigReader scene = cfg->Section("scene");
  ASSERT_TRUE(scene.Get("objects", &objects, 0, 64).ok());
  ASSERT_TRUE(scene.Get("size", &size, 3).ok());
  EXPECT_DOUBLE_EQ(voxel, 0.02);
  EXPECT_EQ(name, "room");
  EXPECT_TRUE(mesh);
  EXPECT_EQ(objects, 7);
  EXPECT_EQ(untouched, 42);
  EXPECT_EQ(size, (std::vector<double>{1, 2, 3}));
  EXPECT_TRUE(cfg->Finish().ok());
}

TEST(ConfigTest, UnknownKeysNameKeyAndFile) {
  auto cfg = ConfigReader::FromString("a: 1\nscene:\n  objects: 3\n  typo_key: 4\n", "presets/x.yaml");
  ASSERT_TRUE(cfg.ok());
  int a = 0, objects = 0;
  ASSERT_TRUE(cfg->Get("a", &a, 0, 10).ok());
  ConfigReader scene = cfg->Section("scene");
  ASSERT_TRUE(scene.Get("objects", &objects, 0, 10).ok());
  const Status s = cfg->Finish();
  ASSERT_FALSE(s.ok());
  EXPECT_NE(s.message().find("presets/x.yaml"), std::string::npos) << s.message();
  EXPECT_NE(s.message().find("scene.typo_key"), std::string::npos) << s.message();
}

TEST(ConfigTest, RangeAndTypeErrors) {
  auto cfg = ConfigReader::FromString("v: 5.5\nn: 2.5\nb: maybe\nmode: fast\nlist: [1, x]\n", "c.yaml");
  ASSERT_TRUE(cfg.ok());
  double v = 0;
  int n = 0;
  bool b = false;
  std::string mode = "slow";
  std::vector<double> list;
  const Status sv = cfg->Get("v", &v, 0.0, 1.0);
  EXPECT_EQ(sv.code(), StatusCode::kOutOfRange);
  EXPECT_NE(sv.message().find("'v'"), std::string::npos);
  EXPECT_DOUBLE_EQ(v, 0.0);  // unchanged on error
  EXPECT_NE(cfg->Get("n", &n, 0, 10).message().find("integer"), std::string::npos);
  EXPECT_FALSE(cfg->Get("b", &b).ok());
  EXPECT_NE(cfg->GetChoice("mode", &mode, {"slow", "exact"}).message().find("slow, exact"), std::string::npos);
  EXPECT_FALSE(cfg->Get("list", &list).ok());
}

TEST(ConfigTest, BadYamlAndMissingFile) {
  EXPECT_FALSE(ConfigReader::FromString("a: [1, 2\n", "broken.yaml").ok());
  EXPECT_FALSE(ConfigReader::FromString("- 1\n- 2\n", "list.yaml").ok());
  auto missing = ConfigReader::FromFile("/nonexistent/x.yaml");
  EXPECT_EQ(missing.status().code(), StatusCode::kNotFound);
  auto cfg = ConfigReader::FromString("scene: 3\n", "s.yaml");
  ASSERT_TRUE(cfg.ok());
  cfg->Section("scene");
  EXPECT_NE(cfg->Finish().message().find("must be a mapping"), std::string::npos);
}

}  // namespace
}  // namespace tandem
