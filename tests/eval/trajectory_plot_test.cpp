#include "tandem/eval/trajectory_plot.h"

#include <cmath>

#include <gtest/gtest.h>

#include "test_utils.h"

namespace tandem::eval {
namespace {

size_t CountColor(const ImageRgb& img, Rgb8 c) {
  size_t n = 0;
  for (const Rgb8& p : img.pixels()) n += p.r == c.r && p.g == c.g && p.b == c.b;
  return n;
}

void MakeLoops(Trajectory* ref, Trajectory* est) {
  for (int i = 0; i < 200; ++i) {
    const double a = 2 * M_PI * i / 200.0;
    ref->push_back({double(i), SE3(Eigen::Quaterniond::Identity(), Vec3(3 * std::cos(a), 2 * std::sin(a), 0.1))});
    est->push_back({double(i), SE3(Eigen::Quaterniond::Identity(),
                                   Vec3(3.2 * std::cos(a), 2.1 * std::sin(a) + 0.1, 0.12))});
  }
}

TEST(PlotTrajectories, WritesPngOfRequestedSizeWithBothColours) {
  Trajectory ref, est;
  MakeLoops(&ref, &est);
  TrajectoryPlotOptions opt;
  opt.width = 640;
  opt.height = 480;
  opt.title = "ATE RMSE 0.1234 m (sim3, 200 poses)";
  auto img = PlotTrajectories(ref, est, opt);
  ASSERT_TRUE(img.ok()) << img.status().ToString();
  const std::string path = ::tandem::testing::MakeTempDir("plot") + "/traj.png";
  ASSERT_TRUE(WritePng(path, *img).ok());
  auto back = ReadPngRgb(path);
  ASSERT_TRUE(back.ok()) << back.status().ToString();
  EXPECT_EQ(back->width(), 640);
  EXPECT_EQ(back->height(), 480);
  EXPECT_GT(CountColor(*back, kPlotReferenceColor), 500u);
  EXPECT_GT(CountColor(*back, kPlotEstimateColor), 500u);
  EXPECT_GT(CountColor(*back, Rgb8{0, 0, 0}), 500u);  // frame, ticks and text
}

TEST(PlotTrajectories, ChoosesThePlaneOfLargestExtent) {
  // A loop in x-z (y nearly constant, as a y-down camera world): the plot must
  // not collapse it to a line, so many pixels are drawn.
  Trajectory ref, est;
  for (int i = 0; i < 100; ++i) {
    const double a = 2 * M_PI * i / 100.0;
    ref.push_back({double(i), SE3(Eigen::Quaterniond::Identity(), Vec3(std::cos(a), 0.01 * i, std::sin(a)))});
  }
  auto img = PlotTrajectories(ref, est, {});
  ASSERT_TRUE(img.ok());
  EXPECT_GT(CountColor(*img, kPlotReferenceColor), 2000u);
  EXPECT_EQ(CountColor(*img, kPlotEstimateColor) > 0, true);  // legend sample only
}

TEST(PlotTrajectories, RejectsBadInput) {
  Trajectory ref, est;
  EXPECT_FALSE(PlotTrajectories(ref, est, {}).ok());
  MakeLoops(&ref, &est);
  TrajectoryPlotOptions tiny;
  tiny.width = 50;
  EXPECT_FALSE(PlotTrajectories(ref, est, tiny).ok());
  // A single pose still plots.
  EXPECT_TRUE(PlotTrajectories(Trajectory(ref.begin(), ref.begin() + 1), {}, {}).ok());
}

}  // namespace
}  // namespace tandem::eval
