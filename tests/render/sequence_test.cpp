#include "tandem/render/sequence.h"

#include <cmath>
#include <cstring>
#include <fstream>
#include <sstream>

#include <gtest/gtest.h>

#include "tandem/common/config.h"
#include "tandem/common/io.h"
#include "tandem/common/mesh.h"
#include "test_utils.h"

namespace tandem::render {
namespace {

std::vector<std::string> DataLines(const std::string& text) {
  std::vector<std::string> lines;
  std::istringstream in(text);
  for (std::string line; std::getline(in, line);) {
    if (!line.empty() && line[0] != '#') lines.push_back(line);
  }
  return lines;
}

// (g) Every file of the layout is written and reads back to what the
// in-memory API produces.
TEST(renderSequence, WritesTheSyntheticLayoutAndItReadsBack) {
  const std::string dir = testing::MakeTempDir("render_sequence");
  SequenceOptions options;
  options.camera = DefaultCamera().Resized(80, 60);
  options.trajectory.num_frames = 6;
  options.photometric = PhotometricPreset();
  options.photometric.motion_blur_samples = 1;
  options.preset = "photometric";
  int progress_calls = 0;
  ASSERT_TRUE(WriteSequence(dir, options, 31, [&](int done, int total) {
                EXPECT_EQ(done, ++progress_calls);
                EXPECT_EQ(total, 6);
              }).ok());
  EXPECT_EQ(progress_calls, 6);

  // sequence.yaml: valid YAML with the keys the dataset reader uses.
  StatusOr<ConfigReader> yaml = ConfigReader::FromFile(dir + "/sequence.yaml");
  ASSERT_TRUE(yaml.ok()) << yaml.status().ToString();
  std::string format;
  int version = 0, width = 0, height = 0, num_frames = 0, seed = 0;
  double fx = 0, fy = 0, cx = 0, cy = 0, depth_scale = 0, fps = 0;
  ASSERT_TRUE(yaml->Get("format", &format).ok());
  ASSERT_TRUE(yaml->Get("version", &version, 0, 100).ok());
  ASSERT_TRUE(yaml->Get("seed", &seed, 0, 1 << 30).ok());
  ASSERT_TRUE(yaml->Get("width", &width, 0, 100000).ok());
  ASSERT_TRUE(yaml->Get("height", &height, 0, 100000).ok());
  ASSERT_TRUE(yaml->Get("fx", &fx, 0, 1e6).ok());
  ASSERT_TRUE(yaml->Get("fy", &fy, 0, 1e6).ok());
  ASSERT_TRUE(yaml->Get("cx", &cx, -1e6, 1e6).ok());
  ASSERT_TRUE(yaml->Get("cy", &cy, -1e6, 1e6).ok());
  ASSERT_TRUE(yaml->Get("depth_scale", &depth_scale, 0, 1e6).ok());
  ASSERT_TRUE(yaml->Get("fps", &fps, 0, 1e6).ok());
  ASSERT_TRUE(yaml->Get("num_frames", &num_frames, 0, 1 << 30).ok());
  EXPECT_TRUE(yaml->Has("render"));
  EXPECT_EQ(format, "tandem-synthetic");
  EXPECT_EQ(version, 1);
  EXPECT_EQ(seed, 31);
  EXPECT_EQ(width, 80);
  EXPECT_EQ(height, 60);
  EXPECT_DOUBLE_EQ(fx, options.camera.fx);
  EXPECT_DOUBLE_EQ(cy, options.camera.cy);
  EXPECT_EQ(depth_scale, 5000.0);
  EXPECT_EQ(fps, 30.0);
  EXPECT_EQ(num_frames, 6);

  // The same frames in memory.
  const Scene scene = GenerateScene(options.scene, 31).value();
  const std::vector<SE3> poses = GenerateTrajectory(scene, options.trajectory, 31).value();
  const std::vector<double> gains = GenerateExposureGains(options.photometric, 6, 30.0, 31);
  const Renderer renderer(scene, options.camera);

  const std::vector<std::string> rgb_lines = DataLines(ReadFile(dir + "/rgb.txt").value());
  const std::vector<std::string> depth_lines = DataLines(ReadFile(dir + "/depth.txt").value());
  const std::vector<std::string> exposure_lines = DataLines(ReadFile(dir + "/exposure.txt").value());
  ASSERT_EQ(rgb_lines.size(), 6u);
  ASSERT_EQ(depth_lines.size(), 6u);
  ASSERT_EQ(exposure_lines.size(), 6u);
  EXPECT_EQ(rgb_lines[1], "0.033333 rgb/000001.png");
  EXPECT_EQ(depth_lines[5], "0.166667 depth/000005.png");
  for (int i = 0; i < 6; ++i) {
    double stamp = 0, gain = 0;
    std::istringstream(exposure_lines[size_t(i)]) >> stamp >> gain;
    EXPECT_NEAR(stamp, i / 30.0, 1e-6);
    EXPECT_NEAR(gain, gains[size_t(i)], 1e-8);

    const RenderedFrame expected = renderer.Render(poses[size_t(i)], FrameParams(options.photometric, gains[size_t(i)], 31, i));
    char name[32];
    std::snprintf(name, sizeof(name), "%06d.png", i);
    const StatusOr<ImageRgb> rgb = ReadPngRgb(dir + "/rgb/" + name);
    ASSERT_TRUE(rgb.ok()) << rgb.status().ToString();
    ASSERT_EQ(rgb->width(), 80);
    EXPECT_EQ(0, std::memcmp(rgb->data(), expected.rgb.data(), rgb->size() * sizeof(Rgb8))) << name;
    const StatusOr<DepthMap> depth = ReadDepthPng(dir + "/depth/" + name, 5000.0);
    ASSERT_TRUE(depth.ok()) << depth.status().ToString();
    for (size_t k = 0; k < depth->size(); ++k) {
      ASSERT_NEAR(depth->data()[k], expected.depth.data()[k], 0.5 / 5000.0 + 1e-6) << name << " pixel " << k;
    }
  }

  const StatusOr<Trajectory> gt = ReadTumTrajectory(dir + "/groundtruth.txt");
  ASSERT_TRUE(gt.ok()) << gt.status().ToString();
  ASSERT_EQ(gt->size(), 6u);
  for (size_t i = 0; i < 6; ++i) {
    EXPECT_NEAR((*gt)[i].timestamp, double(i) / 30.0, 1e-9);
    EXPECT_LT(((*gt)[i].T_world_cam.translation() - poses[i].translation()).norm(), 1e-6);
    EXPECT_LT(RotationAngle((*gt)[i].T_world_cam.inverse() * poses[i]), 1e-6);
  }

  const StatusOr<TriangleMesh> mesh = ReadPly(dir + "/mesh.ply");
  ASSERT_TRUE(mesh.ok()) << mesh.status().ToString();
  EXPECT_EQ(mesh->vertices.size(), scene.mesh().vertices.size());
  EXPECT_EQ(mesh->triangles.size(), scene.mesh().triangles.size());
  EXPECT_EQ(mesh->colors.size(), mesh->vertices.size());
  EXPECT_EQ(mesh->vertices[100], scene.mesh().vertices[100]);
}

TEST(renderSequence, ExposureIsOneWhenCleanAndErrorsAreReported) {
  const std::string dir = testing::MakeTempDir("render_sequence_clean");
  SequenceOptions options;
  options.camera = DefaultCamera().Resized(32, 24);
  options.trajectory.num_frames = 2;
  ASSERT_TRUE(WriteSequence(dir, options, 2).ok());
  for (const std::string& line : DataLines(ReadFile(dir + "/exposure.txt").value())) {
    EXPECT_EQ(line.substr(line.find(' ') + 1), "1") << line;
  }

  // A directory below a regular file cannot be created.
  ASSERT_TRUE(WriteFile(dir + "/plain_file", "x").ok());
  const Status unwritable = WriteSequence(dir + "/plain_file/sub", options, 2);
  EXPECT_FALSE(unwritable.ok());
  EXPECT_NE(unwritable.message().find("plain_file"), std::string::npos) << unwritable.message();

  options.trajectory.fps = -1;
  const Status bad = WriteSequence(dir, options, 2);
  EXPECT_EQ(bad.code(), StatusCode::kInvalidArgument);
  EXPECT_NE(bad.message().find("fps"), std::string::npos) << bad.message();
}

}  // namespace
}  // namespace tandem::render
