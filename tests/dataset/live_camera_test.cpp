// The live source, fed by a real video file written with OpenCV.
#include "tandem/dataset/live_camera.h"

#include <opencv2/core.hpp>
#include <opencv2/videoio.hpp>

#include <chrono>
#include <thread>

#include <gtest/gtest.h>

#include "test_utils.h"

namespace tandem {
namespace {

std::string WriteVideo(int frames) {
  const std::string path = testing::MakeTempDir("live") + "/clip.avi";
  cv::VideoWriter writer(path, cv::VideoWriter::fourcc('M', 'J', 'P', 'G'), 30, cv::Size(64, 48));
  if (!writer.isOpened()) return "";
  for (int i = 0; i < frames; ++i) writer.write(cv::Mat(48, 64, CV_8UC3, cv::Scalar(0, 0, 5 * i)));  // BGR: red ramps
  return path;
}

TEST(LiveCameraTest, DeliversEveryFrameOfAFileInOrder) {
  const std::string path = WriteVideo(20);
  if (path.empty()) GTEST_SKIP() << "this OpenCV build cannot write MJPG video";
  LiveCameraOptions opt;
  opt.source = path;
  opt.keep_all_frames = true;
  auto cam = LiveCamera::Open(opt);
  ASSERT_TRUE(cam.ok()) << cam.status().ToString();
  EXPECT_EQ((*cam)->camera().width, 64);
  Frame f;
  int n = 0;
  int last_red = -1;
  while (true) {
    auto more = (*cam)->Next(&f);
    ASSERT_TRUE(more.ok());
    if (!*more) break;
    EXPECT_GE(f.rgb(10, 10).r + 3, last_red);  // JPEG is lossy; order must hold
    last_red = f.rgb(10, 10).r;
    ++n;
  }
  EXPECT_EQ(n, 20);
  EXPECT_NEAR(last_red, 95, 4);
  EXPECT_EQ((*cam)->dropped_frames(), 0u);
}

TEST(LiveCameraTest, ASlowConsumerGetsTheNewestFrame) {
  const std::string path = WriteVideo(60);
  if (path.empty()) GTEST_SKIP() << "this OpenCV build cannot write MJPG video";
  LiveCameraOptions opt;
  opt.source = path;
  auto cam = LiveCamera::Open(opt);
  ASSERT_TRUE(cam.ok());
  // Wait for the file to be decoded entirely, then ask once.
  std::this_thread::sleep_for(std::chrono::milliseconds(500));
  Frame f;
  auto more = (*cam)->Next(&f);
  ASSERT_TRUE(more.ok());
  ASSERT_TRUE(*more);
  EXPECT_GT(f.rgb(10, 10).r, 250);  // the last frame, not the first
  EXPECT_GT((*cam)->dropped_frames(), 50u);
}

TEST(LiveCameraTest, UnopenableSourceIsAClearError) {
  LiveCameraOptions opt;
  opt.source = "/nonexistent/video.avi";
  auto cam = LiveCamera::Open(opt);
  ASSERT_FALSE(cam.ok());
  EXPECT_NE(cam.status().message().find("/nonexistent/video.avi"), std::string::npos);
}

}  // namespace
}  // namespace tandem
