// One full session with CVA-MVSNet depth over the real tandem_server process
// on loopback: keyframes without sensor depth (images, poses and the mean
// scene depth the VO would send), windows, marginalisation; the server
// predicts each reference keyframe's depth with the committed weights at a
// small CPU size, fuses it, meshes and ray-casts depth back. Checks: the
// references are fused, the ray-cast depth the client receives decodes and
// agrees with the renderer's depth, and the mesh has blocks.
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <cmath>
#include <csignal>
#include <cstdio>
#include <cstdlib>
#include <fstream>

#include <gtest/gtest.h>

#include "service_test_utils.h"
#include "tandem/service/image_codec.h"
#include "tandem/service/mvs_depth_source.h"
#include "test_utils.h"

namespace tandem::service::testing {
namespace {

// Stops the server on every exit path of the test (a failed ASSERT too).
struct KillOnExit {
  ServerProcess* server;
  ~KillOnExit() {
    if (server->pid > 0) {
      kill(server->pid, SIGKILL);
      waitpid(server->pid, nullptr, 0);
    }
  }
};

TEST(MvsSessionTest, FullSessionWithCvaMvsNetDepthOverTheServerProcess) {
  if (!CvaMvsNetAvailable()) GTEST_SKIP() << "this build has no LibTorch, so no CVA-MVSNet";
  // TANDEM_TEST_MVS_DEVICE=cuda (deploy/gpu-service-check.sh): CVA-MVSNet and
  // the TSDF map on CUDA with the GPU weights (the bounds below were measured
  // on the CPU); default: both on the CPU.
  const char* env_device = std::getenv("TANDEM_TEST_MVS_DEVICE");
  const std::string device = env_device && *env_device ? env_device : "cpu";
  const std::string map_device = device == "cpu" ? "cpu" : "cuda";
  const std::string weights = DefaultMvsWeightsPath(device);
  if (!std::ifstream(weights).good()) GTEST_SKIP() << "no MVS weight file at " << weights;
  std::printf("mvs_session_test: MVS device %s, map device %s, weights %s\n", device.c_str(), map_device.c_str(),
              weights.c_str());
  const std::string dir = tandem::testing::MakeTempDir("mvs_session_test");
  // Small CPU network input (320x240 -> 160x128) and 3 views: seconds on 2
  // cores; on CUDA the camera size cropped to multiples of 32 (320x224).
  const std::string config = "depth_source: cva_mvsnet\n"
                             "map:\n  device: " + map_device + "\n  min_confidence: 0.5\n"
                             "mvs:\n  device: " + device + "\n  cpu_width: 160\n  cpu_height: 128\n  num_views: 3\n"
                             "  weights: \"" + weights + "\"\n";
  ServerProcess server = LaunchServer(TANDEM_SERVER_EXE, dir + "/store", config);
  KillOnExit guard{&server};
  ASSERT_GT(server.port, 0) << "tandem_server did not start: " << server.Log();

  const Sequence seq = MakeSequence(7, 5);
  auto stub = Connect(server.port);
  v1::OpenSessionResponse s;
  {
    grpc::ClientContext ctx;
    v1::OpenSessionRequest req;
    *req.mutable_camera() = CameraProto(seq.camera);
    ASSERT_TRUE(stub->OpenSession(&ctx, req, &s).ok());
  }
  // The client's stream without sensor depth; the mean depth of the frame
  // stands in for the mean of the VO's sparse points (same scale here).
  std::vector<v1::ClientMessage> messages = SessionMessages(seq);
  size_t kf_index = 0;
  for (v1::ClientMessage& m : messages) {
    if (!m.has_keyframe()) continue;
    m.mutable_keyframe()->clear_sensor_depth();
    double sum = 0;
    size_t n = 0;
    for (float d : seq.frames[kf_index].depth.pixels()) {
      if (IsValidDepth(d)) sum += d, ++n;
    }
    ASSERT_GT(n, 0u);
    m.mutable_keyframe()->set_mean_sparse_depth(sum / double(n));
    ++kf_index;
  }
  const TrackResult r = RunTrack(stub.get(), s.session_id(), s.token(), messages, /*paced=*/true);
  ASSERT_TRUE(r.status.ok()) << r.status.error_message();

  // Every keyframe that was a window's second-newest member is fused (the
  // first window has one member: MVS waits for a second keyframe). The
  // first reference has no earlier prediction to check its depth against
  // (map.consistency_*, on by default): it is reported skipped first, then
  // fused with the next window, where the next prediction confirms it.
  const v1::KeyframeStatus* first = r.Last(1, v1::KeyframeStatus::CODE_SKIPPED);
  ASSERT_NE(first, nullptr) << "keyframe 1 should first be skipped as unconfirmed";
  EXPECT_NE(first->message().find("no earlier MVS depth"), std::string::npos) << first->message();
  for (uint64_t id = 1; id + 1 <= seq.frames.size(); ++id) {
    EXPECT_NE(r.Last(id, v1::KeyframeStatus::CODE_FUSED), nullptr) << "keyframe " << id << " not fused";
  }
  // Ray-cast depth comes back for the newest keyframes and agrees with the
  // renderer's depth where it has a surface.
  ASSERT_GE(r.depths.size(), seq.frames.size() - 1);
  const v1::RenderedDepth& last = r.depths.back();
  ASSERT_EQ(last.keyframe_id(), seq.frames.size());
  auto raw = DecodePng16(last.depth().png16());
  ASSERT_TRUE(raw.ok()) << raw.status().message();
  const DepthMap cast = U16ToDepth(*raw, last.depth().scale());
  const DepthMap& gt = seq.frames.back().depth;
  ASSERT_EQ(cast.width(), gt.width());
  std::vector<double> rel;
  for (size_t p = 0; p < cast.size(); ++p) {
    if (IsValidDepth(cast.data()[p]) && IsValidDepth(gt.data()[p])) {
      rel.push_back(std::abs(cast.data()[p] - gt.data()[p]) / gt.data()[p]);
    }
  }
  const double covered = double(rel.size()) / double(cast.size());
  ASSERT_FALSE(rel.empty());
  std::nth_element(rel.begin(), rel.begin() + rel.size() / 2, rel.end());
  const double median_rel = rel[rel.size() / 2];
  std::printf("ray-cast depth: %.1f %% of pixels, median relative error %.3f\n", 100 * covered, median_rel);
  // Measured on the 2-core CI-class machine with the CPU-trained weights at
  // 160x128, 3 views: without the consistency filter 93.3 % of pixels,
  // median relative error 0.156 (a network with random weights or a wrong
  // depth range gives > 0.4); with it (map.consistency_* defaults: the first
  // reference and the pixels no earlier prediction confirms are not fused)
  // 24.0 % of pixels, 0.121.
  EXPECT_GT(covered, 0.15);
  EXPECT_LT(median_rel, 0.2);

  const Snapshot mesh = TakeSnapshot(stub.get(), s.session_id(), s.viewer_token());
  ASSERT_TRUE(mesh.status.ok());
  EXPECT_GT(mesh.blocks.size(), 20u);

  EXPECT_EQ(server.Terminate(), 0) << server.Log();
}

}  // namespace
}  // namespace tandem::service::testing
