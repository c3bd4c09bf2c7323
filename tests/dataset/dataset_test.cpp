#include "tandem/dataset/dataset.h"

#include <filesystem>
#include <fstream>

#include <gtest/gtest.h>

#include "test_utils.h"

namespace tandem {
namespace {
namespace fs = std::filesystem;

double Mean(const ImageF& img) {
  double s = 0;
  for (float v : img.pixels()) s += v;
  return s / img.size();
}

TEST(DatasetTest, EurocStaticFramesRectifiedTo640x480) {
  TANDEM_REQUIRE_SHARED(root, "euroc_v101_static30");
  auto ds = OpenDataset(root);
  ASSERT_TRUE(ds.ok()) << ds.status().ToString();
  EXPECT_EQ((*ds)->kind(), "euroc");
  ASSERT_EQ((*ds)->size(), 30u);
  const PinholeCamera& K = (*ds)->camera();
  EXPECT_EQ(K.width, 640);
  EXPECT_EQ(K.height, 480);
  // The barrel lens sees more than its K suggests: undistorted, the middle
  // row spans normalised x in about [-1.02, 1.09], so the crop's fx is
  // 640 / 2.11 = 303 px, below K's 458.7 * 640 / 752 = 390 px.
  EXPECT_NEAR(K.fx, 303.4, 1.0);
  EXPECT_NEAR(K.fy, 419.1, 1.0);
  EXPECT_NEAR(K.cx, 319.5, 40);
  EXPECT_NEAR(K.cy, 239.5, 40);
  EXPECT_NEAR((*ds)->timestamp(1) - (*ds)->timestamp(0), 0.05, 1e-3);
  auto f = (*ds)->Load(0);
  ASSERT_TRUE(f.ok()) << f.status().ToString();
  EXPECT_EQ(f->gray.width(), 640);
  EXPECT_GT(Mean(f->gray), 20.0);  // a real, exposed image
  // The crop leaves no black border: every rectified pixel had input.
  size_t zeros = 0;
  for (float v : f->gray.pixels()) zeros += v == 0.0f;
  EXPECT_LT(zeros, f->gray.size() / 1000);
  EXPECT_TRUE((*ds)->ground_truth().empty());  // this excerpt ships no state_groundtruth
  EXPECT_FALSE((*ds)->Load(30).ok());
}

TEST(DatasetTest, EurocGroundTruthBecomesCameraPoses) {
  TANDEM_REQUIRE_SHARED(shared, "euroc_v101_static30/mav0/cam0");
  const std::string root = testing::MakeTempDir("euroc");
  fs::create_directories(root + "/mav0/cam0/data");
  fs::create_directories(root + "/mav0/state_groundtruth_estimate0");
  fs::copy_file(shared + "/sensor.yaml", root + "/mav0/cam0/sensor.yaml");
  fs::copy_file(shared + "/data/1403715273262142976.png", root + "/mav0/cam0/data/1403715273262142976.png");
  std::ofstream(root + "/mav0/cam0/data.csv") << "#timestamp [ns],filename\n1403715273262142976,1403715273262142976.png\n";
  std::ofstream(root + "/mav0/state_groundtruth_estimate0/data.csv")
      << "#timestamp, p_RS_R_x [m], p_RS_R_y [m], p_RS_R_z [m], q_RS_w [], q_RS_x [], q_RS_y [], q_RS_z []\n"
      << "1403715273250000000,1,2,3,1,0,0,0\n1403715273275000000,1,2,3,1,0,0,0\n";
  auto ds = OpenEuroc(root);
  ASSERT_TRUE(ds.ok()) << ds.status().ToString();
  auto f = (*ds)->Load(0);
  ASSERT_TRUE(f.ok());
  ASSERT_TRUE(f->has_pose);
  // Body at (1,2,3) with identity rotation: the camera sits at T_BS's offset.
  EXPECT_NEAR(f->T_world_cam.translation().x(), 1 - 0.0216401454975, 1e-9);
  EXPECT_NEAR(f->T_world_cam.translation().y(), 2 - 0.064676986768, 1e-9);
  EXPECT_NEAR(f->T_world_cam.rotation()(0, 1), -0.999880929698, 1e-6);
}

TEST(DatasetTest, EurocErrorsNameThePath) {
  TANDEM_REQUIRE_SHARED(shared, "euroc_v101_static30/mav0/cam0");
  const std::string root = testing::MakeTempDir("euroc_bad");
  fs::create_directories(root + "/mav0/cam0/data");
  fs::copy_file(shared + "/sensor.yaml", root + "/mav0/cam0/sensor.yaml");
  std::ofstream(root + "/mav0/cam0/data.csv") << "#timestamp [ns],filename\n12x,missing.png\n";
  auto bad = OpenEuroc(root);
  ASSERT_FALSE(bad.ok());
  EXPECT_NE(bad.status().message().find("data.csv:2"), std::string::npos) << bad.status().message();
  std::ofstream(root + "/mav0/cam0/data.csv") << "#timestamp [ns],filename\n100,missing.png\n";
  auto ds = OpenEuroc(root);
  ASSERT_TRUE(ds.ok());
  auto f = (*ds)->Load(0);
  ASSERT_FALSE(f.ok());
  EXPECT_NE(f.status().message().find("missing.png"), std::string::npos);
  std::ofstream(root + "/mav0/cam0/sensor.yaml") << "resolution: [752]\n";
  EXPECT_NE(OpenEuroc(root).status().message().find("resolution"), std::string::npos);
  EXPECT_EQ(OpenEuroc("/nonexistent").status().code(), StatusCode::kNotFound);
}

TEST(DatasetTest, TumLayoutOnIclNuimFrames) {
  TANDEM_REQUIRE_SHARED(icl, "icl_nuim_living_kf5");
  // Lay the five ICL-NUIM keyframes out as a TUM RGB-D sequence.
  const std::string root = testing::MakeTempDir("tum");
  std::ofstream rgb(root + "/rgb.txt"), depth(root + "/depth.txt");
  rgb << "# timestamp filename\n";
  for (int i = 1; i <= 5; ++i) {
    fs::create_symlink(icl + "/c" + std::to_string(i) + ".png", root + "/c" + std::to_string(i) + ".png");
    fs::create_symlink(icl + "/d" + std::to_string(i) + ".png", root + "/d" + std::to_string(i) + ".png");
    rgb << i << ".0 c" << i << ".png\n";
    depth << i << ".005 d" << i << ".png\n";
  }
  rgb.close();
  depth.close();
  TumOptions opt;
  opt.camera = {481.2, -480.0, 319.5, 239.5, 640, 480};
  auto ds = OpenTum(root, opt);
  ASSERT_TRUE(ds.ok()) << ds.status().ToString();
  ASSERT_EQ((*ds)->size(), 5u);
  auto f = (*ds)->Load(2);
  ASSERT_TRUE(f.ok()) << f.status().ToString();
  ASSERT_EQ(f->depth.width(), 640);
  // A living room seen from inside: most pixels have depth, 0.5-6 m.
  const size_t valid = CountValid(f->depth);
  EXPECT_GT(valid, f->depth.size() * 9 / 10);
  double sum = 0;
  for (float d : f->depth.pixels()) sum += IsValidDepth(d) ? d : 0;
  EXPECT_GT(sum / valid, 0.5);
  EXPECT_LT(sum / valid, 6.0);
  EXPECT_FALSE(f->has_pose);
  // Depth too far in time is not associated.
  opt.max_depth_time_diff_s = 0.001;
  auto strict = OpenTum(root, opt);
  ASSERT_TRUE(strict.ok());
  EXPECT_TRUE((*strict)->Load(0)->depth.empty());
}

TEST(DatasetTest, TumGroundTruthIsInterpolated) {
  TANDEM_REQUIRE_SHARED(gt, "trajectories/freiburg1_xyz-groundtruth.txt");
  const std::string root = testing::MakeTempDir("tum_gt");
  fs::copy_file(gt, root + "/groundtruth.txt");
  ImageRgb img(8, 6, Rgb8{10, 20, 30});
  ASSERT_TRUE(WritePng(root + "/a.png", img).ok());
  std::ofstream(root + "/rgb.txt") << "1305031102.211214 a.png\n";  // fr1_xyz's first rgb stamp
  TumOptions opt;
  opt.camera = {10, 10, 3.5, 2.5, 8, 6};
  auto ds = OpenTum(root, opt);
  ASSERT_TRUE(ds.ok()) << ds.status().ToString();
  EXPECT_EQ((*ds)->ground_truth().size(), 3000u);  // 3003 lines, 3 comments
  auto f = (*ds)->Load(0);
  ASSERT_TRUE(f.ok());
  ASSERT_TRUE(f->has_pose);
  // groundtruth.txt: 1305031102.2058 (x 1.3329), 1305031102.2159 (x 1.3303).
  const double alpha = (0.211214 - 0.2058) / (0.2159 - 0.2058);
  EXPECT_NEAR(f->T_world_cam.translation().x(), 1.3329 + (1.3303 - 1.3329) * alpha, 1e-6);
  EXPECT_NEAR(f->gray(0, 0), 0.299 * 10 + 0.587 * 20 + 0.114 * 30, 1e-3);
  // Wrong image size for the camera is an error naming the file.
  opt.camera.width = 9;
  auto wrong = OpenTum(root, opt);
  ASSERT_TRUE(wrong.ok());
  auto wf = (*wrong)->Load(0);
  ASSERT_FALSE(wf.ok());
  EXPECT_NE(wf.status().message().find("a.png"), std::string::npos);
}

TEST(DatasetTest, SyntheticLayout) {
  const std::string root = testing::MakeTempDir("synthetic");
  fs::create_directories(root + "/rgb");
  fs::create_directories(root + "/depth");
  std::ofstream(root + "/sequence.yaml") << "format: tandem-synthetic\nversion: 1\nseed: 3\nwidth: 8\nheight: 6\n"
                                            "fx: 10\nfy: 10\ncx: 3.5\ncy: 2.5\ndepth_scale: 5000\nfps: 30\n"
                                            "num_frames: 2\n";
  std::ofstream rgb(root + "/rgb.txt"), depth(root + "/depth.txt"), exposure(root + "/exposure.txt");
  Trajectory traj;
  for (int i = 0; i < 2; ++i) {
    char name[32];
    std::snprintf(name, sizeof(name), "%06d.png", i);
    ASSERT_TRUE(WritePng(root + "/rgb/" + name, ImageRgb(8, 6, Rgb8{uint8_t(100 + i), 0, 0})).ok());
    ASSERT_TRUE(WriteDepthPng(root + "/depth/" + name, DepthMap(8, 6, 1.5f + i), 5000).ok());
    rgb << i / 30.0 << " rgb/" << name << "\n";
    depth << i / 30.0 << " depth/" << name << "\n";
    exposure << i / 30.0 << " " << 1.0 + 0.5 * i << "\n";
    traj.push_back({i / 30.0, SE3(Eigen::Quaterniond::Identity(), Vec3(0.1 * i, 0, 0))});
  }
  rgb.close();
  depth.close();
  exposure.close();
  ASSERT_TRUE(WriteTumTrajectory(root + "/groundtruth.txt", traj).ok());
  auto ds = OpenDataset(root);
  ASSERT_TRUE(ds.ok()) << ds.status().ToString();
  EXPECT_EQ((*ds)->kind(), "synthetic");
  auto f = (*ds)->Load(1);
  ASSERT_TRUE(f.ok()) << f.status().ToString();
  EXPECT_NEAR(f->depth(3, 3), 2.5f, 1e-4);
  EXPECT_DOUBLE_EQ(f->exposure, 1.5);
  ASSERT_TRUE(f->has_pose);
  EXPECT_NEAR(f->T_world_cam.translation().x(), 0.1, 1e-9);
  EXPECT_EQ(f->rgb(0, 0).r, 101);

  auto source = MakeDatasetSource(std::shared_ptr<const Dataset>(std::move(*ds)));
  Frame frame;
  int n = 0;
  while (true) {
    auto more = source->Next(&frame);
    ASSERT_TRUE(more.ok());
    if (!*more) break;
    ++n;
  }
  EXPECT_EQ(n, 2);

  std::ofstream(root + "/sequence.yaml") << "format: tandem-synthetic\nversion: 7\n";
  EXPECT_NE(OpenSynthetic(root).status().message().find("version 7"), std::string::npos);
  EXPECT_FALSE(OpenDataset(testing::MakeTempDir("empty")).ok());
}

}  // namespace
}  // namespace tandem
