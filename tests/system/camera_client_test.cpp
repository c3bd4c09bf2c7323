// tandem_client with a live source (--camera): the error paths that need no
// camera, and a whole session from a video file played as a camera (an
// MJPEG AVI with lens distortion written here with cv::VideoWriter) against
// the tandem_server process with CVA-MVSNet depth.
#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <regex>

#include <opencv2/core.hpp>
#include <opencv2/videoio.hpp>

#include <gtest/gtest.h>

#include "service_test_utils.h"
#include "system_test_utils.h"
#include "tandem/common/io.h"
#include "tandem/dataset/dataset.h"
#include "tandem/dataset/live_camera.h"
#include "tandem/render/renderer.h"
#include "tandem/service/mvs_depth_source.h"
#include "test_utils.h"

namespace tandem::system_testing {
namespace {

// Mild barrel distortion of the raw stream (radial-tangential).
DistortedCamera RawCamera(const PinholeCamera& K) {
  DistortedCamera d;
  d.pinhole = K;
  d.model = DistortionModel::kRadTan;
  d.coeffs = {-0.12, 0.02, 0.0005, -0.0003};
  return d;
}

std::string SensorYaml(const DistortedCamera& d) {
  char buf[512];
  std::snprintf(buf, sizeof buf,
                "%%YAML:1.0\nsensor_type: camera\nrate_hz: 20\nresolution: [%d, %d]\ncamera_model: pinhole\n"
                "intrinsics: [%.6f, %.6f, %.6f, %.6f]\ndistortion_model: radial-tangential\n"
                "distortion_coefficients: [%g, %g, %g, %g]\n",
                d.pinhole.width, d.pinhole.height, d.pinhole.fx, d.pinhole.fy, d.pinhole.cx, d.pinhole.cy,
                d.coeffs[0], d.coeffs[1], d.coeffs[2], d.coeffs[3]);
  return buf;
}

// The rendered (pinhole) frames as the distorted camera `raw` would have
// seen them, written as MJPEG at `fps`. False when OpenCV cannot write it.
bool WriteDistortedVideo(const Dataset& ds, const DistortedCamera& raw, double fps, const std::string& path) {
  const PinholeCamera& K = ds.camera();
  cv::VideoWriter writer(path, cv::VideoWriter::fourcc('M', 'J', 'P', 'G'), fps, cv::Size(K.width, K.height));
  if (!writer.isOpened()) return false;
  // Raw pixel -> pinhole pixel, once.
  std::vector<Eigen::Vector2f> from(size_t(K.width) * K.height);
  for (int v = 0; v < K.height; ++v) {
    for (int u = 0; u < K.width; ++u) {
      const Eigen::Vector3d ray = raw.PixelToRay(u, v);
      from[size_t(v) * K.width + u] = {float(K.fx * ray.x() + K.cx), float(K.fy * ray.y() + K.cy)};
    }
  }
  for (size_t i = 0; i < ds.size(); ++i) {
    auto f = ds.Load(i);
    if (!f.ok()) return false;
    cv::Mat bgr(K.height, K.width, CV_8UC3, cv::Scalar(0, 0, 0));
    for (int v = 0; v < K.height; ++v) {
      for (int u = 0; u < K.width; ++u) {
        const Eigen::Vector2f p = from[size_t(v) * K.width + u];
        const int x0 = int(std::floor(p.x())), y0 = int(std::floor(p.y()));
        if (x0 < 0 || y0 < 0 || x0 + 1 >= K.width || y0 + 1 >= K.height) continue;
        const float ax = p.x() - x0, ay = p.y() - y0;
        auto px = [&](int x, int y) { return f->rgb(x, y); };
        const float w[4] = {(1 - ax) * (1 - ay), ax * (1 - ay), (1 - ax) * ay, ax * ay};
        const auto c00 = px(x0, y0), c10 = px(x0 + 1, y0), c01 = px(x0, y0 + 1), c11 = px(x0 + 1, y0 + 1);
        cv::Vec3b& out = bgr.at<cv::Vec3b>(v, u);
        out[2] = cv::saturate_cast<uint8_t>(w[0] * c00.r + w[1] * c10.r + w[2] * c01.r + w[3] * c11.r);
        out[1] = cv::saturate_cast<uint8_t>(w[0] * c00.g + w[1] * c10.g + w[2] * c01.g + w[3] * c11.g);
        out[0] = cv::saturate_cast<uint8_t>(w[0] * c00.b + w[1] * c10.b + w[2] * c01.b + w[3] * c11.b);
      }
    }
    writer.write(bgr);
  }
  return true;
}

class CameraClientTest : public ::testing::Test {
 protected:
  void SetUp() override { dir_ = tandem::testing::MakeTempDir("camera_client_test"); }
  void TearDown() override { (void)tandem::RemoveTree(dir_); }

  // tandem_client with `args` (after --server), run to its end.
  ChildProcess Run(const std::string& name, std::vector<std::string> args, const std::string& server = "127.0.0.1:1") {
    args.insert(args.begin(), {TANDEM_CLIENT_EXE, "--server", server});
    return ChildProcess::Spawn(args, dir_ + "/" + name);
  }
  // A tandem_client built without tandem_dataset_live says so for --camera
  // (this test is built only where that library is).
  bool ClientHasCamera() {
    ChildProcess p = Run("probe", {"--camera", "0"});
    p.Wait(30);
    return p.Err().find("this build has no live camera") == std::string::npos;
  }
  std::string WriteCalib(const DistortedCamera& d) {
    const std::string path = dir_ + "/sensor.yaml";
    EXPECT_TRUE(WriteFile(path, SensorYaml(d)).ok());
    return path;
  }

  std::string dir_;
};

TEST_F(CameraClientTest, ErrorsNameWhatIsWrong) {
  // Built where tandem_dataset_live is, so the client must have --camera.
  ASSERT_TRUE(ClientHasCamera()) << "tandem_client was built without the live camera (tandem_dataset_live)";
  const DistortedCamera raw = RawCamera(render::DefaultCamera().Resized(320, 240));
  const std::string calib = WriteCalib(raw);
  struct Case {
    std::vector<std::string> args;
    std::string message;
  };
  const Case cases[] = {
      {{"--camera", "0"}, "--camera needs --camera-calib FILE"},
      {{"--camera", "0", "--camera-calib", dir_ + "/missing.yaml"}, dir_ + "/missing.yaml"},
      // A device index no machine has (V4L2 /dev/video97).
      {{"--camera", "97", "--camera-calib", calib}, "cannot open camera/stream '97'"},
      {{"--camera", dir_ + "/no_such_clip.avi", "--camera-calib", calib}, "no_such_clip.avi"},
      {{"--camera", "0", "--dataset", dir_}, "--dataset and --camera exclude each other"},
      {{"--camera", "0", "--camera-calib", calib, "--send-depth"}, "--send-depth needs a dataset with depth"},
      {{"--dataset", dir_, "--camera-calib", calib}, "need --camera"},
      {{"--camera", "0", "--camera-calib", calib, "--camera-size", "64by48"}, "bad value for --camera-size"},
  };
  int i = 0;
  for (const Case& c : cases) {
    ChildProcess p = Run("case" + std::to_string(i++), c.args);
    EXPECT_EQ(p.Wait(30), 2) << ::testing::PrintToString(c.args) << "\n" << p.Logs();
    EXPECT_NE(p.Err().find(c.message), std::string::npos)
        << ::testing::PrintToString(c.args) << ": wanted '" << c.message << "' in\n" << p.Err();
  }
}

TEST_F(CameraClientTest, CalibrationOfAnotherSizeIsRefused) {
  // Built where tandem_dataset_live is, so the client must have --camera.
  ASSERT_TRUE(ClientHasCamera()) << "tandem_client was built without the live camera (tandem_dataset_live)";
  cv::VideoWriter writer(dir_ + "/small.avi", cv::VideoWriter::fourcc('M', 'J', 'P', 'G'), 20, cv::Size(64, 48));
  if (!writer.isOpened()) GTEST_SKIP() << "this OpenCV build cannot write MJPG video";
  for (int i = 0; i < 5; ++i) writer.write(cv::Mat(48, 64, CV_8UC3, cv::Scalar(40, 80, 120)));
  writer.release();
  const std::string calib = WriteCalib(RawCamera(render::DefaultCamera().Resized(320, 240)));
  ChildProcess p = Run("size", {"--camera", dir_ + "/small.avi", "--camera-calib", calib});
  EXPECT_EQ(p.Wait(30), 2) << p.Logs();
  EXPECT_NE(p.Err().find("calibration is for 320x240 but '" + dir_ + "/small.avi' delivers 64x48"), std::string::npos)
      << p.Err();
}

TEST_F(CameraClientTest, PlaybackFpsPacesAVideoFileLikeACamera) {
  cv::VideoWriter writer(dir_ + "/clip.avi", cv::VideoWriter::fourcc('M', 'J', 'P', 'G'), 20, cv::Size(64, 48));
  if (!writer.isOpened()) GTEST_SKIP() << "this OpenCV build cannot write MJPG video";
  for (int i = 0; i < 30; ++i) writer.write(cv::Mat(48, 64, CV_8UC3, cv::Scalar(0, 0, 8 * i)));
  writer.release();
  LiveCameraOptions o;
  o.source = dir_ + "/clip.avi";
  o.playback_fps = -1;  // the file's own 20 frames/s
  auto cam = LiveCamera::Open(o);
  ASSERT_TRUE(cam.ok()) << cam.status().ToString();
  const auto t0 = std::chrono::steady_clock::now();
  Frame f;
  size_t n = 0;
  while (true) {
    auto more = (*cam)->Next(&f);
    ASSERT_TRUE(more.ok());
    if (!*more) break;
    ++n;
  }
  const double s = Seconds(t0);
  // 30 frames at 20/s take 1.5 s (a decoding grabber takes milliseconds);
  // a consumer this fast misses few of them.
  EXPECT_GT(s, 1.3);
  EXPECT_LT(s, 10.0);
  EXPECT_EQ(n + (*cam)->dropped_frames(), 30u);
  EXPECT_GE(n, 20u) << (*cam)->dropped_frames() << " dropped";
  std::printf("30 frames at 20 frames/s delivered in %.2f s, %zu dropped\n", s, (*cam)->dropped_frames());
}

TEST_F(CameraClientTest, VideoFileAsTheLiveCameraStreamsASessionToTheServerProcess) {
  if (!service::CvaMvsNetAvailable()) GTEST_SKIP() << "this build has no LibTorch, so no CVA-MVSNet";
  const std::string weights = service::DefaultMvsWeightsPath("cpu");
  if (!std::ifstream(weights).good()) GTEST_SKIP() << "no MVS weight file at " << weights;
  // Built where tandem_dataset_live is, so the client must have --camera.
  ASSERT_TRUE(ClientHasCamera()) << "tandem_client was built without the live camera (tandem_dataset_live)";
  WriteSequence(dir_ + "/seq", 90, 1);
  auto ds = OpenDataset(dir_ + "/seq");
  ASSERT_TRUE(ds.ok()) << ds.status().ToString();
  const DistortedCamera raw = RawCamera((*ds)->camera());
  const std::string clip = dir_ + "/clip.avi";
  if (!WriteDistortedVideo(**ds, raw, 20, clip)) GTEST_SKIP() << "this OpenCV build cannot write MJPG video";
  const std::string calib = WriteCalib(raw);

  // The camera has no depth: the server predicts it (CVA-MVSNet on the
  // CPU at 160x128, 3 views: seconds per window here).
  const std::string config = "depth_source: cva_mvsnet\nlog_events: false\n"
                             "map:\n  device: cpu\n  min_confidence: 0.5\n"
                             "mvs:\n  device: cpu\n  cpu_width: 160\n  cpu_height: 128\n  num_views: 3\n"
                             "  weights: \"" + weights + "\"\n";
  service::testing::ServerProcess server = service::testing::LaunchServer(TANDEM_SERVER_EXE, dir_ + "/store", config);
  ASSERT_GT(server.port, 0) << "tandem_server did not start: " << server.Log();
  const auto t0 = std::chrono::steady_clock::now();
  ChildProcess client = Run("client",
                            {"--camera", clip, "--camera-calib", calib, "--quiet", "--rates-every", "0",
                             "--session-file", dir_ + "/client.session", "--keyframes-out", dir_ + "/client.kf",
                             "--out", dir_ + "/client.traj", "--finish-timeout", "60"},
                            "127.0.0.1:" + std::to_string(server.port));
  const int rc = client.Wait(100);
  std::printf("camera session: %.1f s\n%s", Seconds(t0), client.Out().c_str());
  ASSERT_EQ(rc, 0) << client.Logs();
  const std::string out = client.Out();
  EXPECT_NE(out.find("camera " + clip + ": 320x240 undistorted, VO in real-time mode"), std::string::npos) << out;
  // Every frame of the file went to the VO or was dropped for a newer one.
  std::smatch m;
  ASSERT_TRUE(std::regex_search(out, m, std::regex(R"(camera: (\d+) frames to the VO, (\d+) dropped by the camera)")))
      << out;
  EXPECT_EQ(std::stoul(m[1]) + std::stoul(m[2]), 90u) << out;
  EXPECT_GE(std::stoul(m[1]), 30u) << out;

  auto stub = service::testing::Connect(server.port);
  const SessionFile s = ReadSessionFile(dir_ + "/client.session");
  const ServerSession held = QuerySession(stub.get(), s);
  ASSERT_TRUE(held.ok) << held.error;
  const std::vector<uint64_t> made = ReadIds(dir_ + "/client.kf");
  EXPECT_GE(made.size(), 3u) << out;
  EXPECT_EQ(held.acknowledged, made);
  size_t fused = 0;
  for (uint64_t id : made) {
    auto it = held.states.find(id);
    ASSERT_NE(it, held.states.end()) << "keyframe " << id << " has no final status";
    EXPECT_NE(it->second.code(), v1::KeyframeStatus::CODE_ERROR) << it->second.message();
    fused += it->second.code() == v1::KeyframeStatus::CODE_FUSED;
  }
  EXPECT_GE(fused, 1u);
  std::string error;
  const v1::MeshFile mesh = DownloadMesh(stub.get(), s, v1::DownloadMeshRequest::FORMAT_DRACO, &error);
  EXPECT_GT(mesh.triangles(), 50u) << error;
  // The trajectory has a pose for (nearly) every frame the VO tracked.
  auto traj = ReadTumTrajectory(dir_ + "/client.traj");
  ASSERT_TRUE(traj.ok()) << traj.status().ToString();
  EXPECT_GE(traj->size(), 20u);
  std::printf("%zu keyframes, %zu fused, %llu triangles, %zu poses\n", made.size(), fused,
              static_cast<unsigned long long>(mesh.triangles()), traj->size());
  EXPECT_EQ(server.Terminate(), 0) << server.Log();
}

}  // namespace
}  // namespace tandem::system_testing
