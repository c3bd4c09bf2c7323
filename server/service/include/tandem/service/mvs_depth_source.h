// CVA-MVSNet as the server's depth source (TANDEM's dense depth).
//
// One MvsEngine per server holds the network (server/mvs CvaMvsNet with a
// weight file) and serialises its use; every session gets its own
// CvaMvsNetDepthSource with its feature cache and depth-range rule:
//   - when a keyframe is stored, its image is resampled to the network size
//     and its features are computed once (CvaMvsNet::ComputeFeatures) and
//     cached with the keyframe; marginalised keyframes drop theirs;
//   - per window: the reference is the second-newest member (TANDEM), the
//     other members (up to num_views - 1 of the newest) are the source
//     views; the depth range follows mvs::DepthRangeRule (d_min 0.01; d_max
//     10x the reference keyframe's mean sparse VO depth, as sent by the
//     client, until a depth was predicted, then 1.5x the last predicted
//     maximum); PredictFromFeatures gives depth and confidence at the
//     network size with the resampled intrinsics. The session then fuses
//     only pixels with confidence >= map.min_confidence (TANDEM's mask)
//     that earlier predictions of the session confirm (multi-view
//     consistency, map.consistency_*: depth_filter.h). With the committed
//     weights the stage-3 confidence (probability of the 4 planes around
//     the expectation, of 4 planes at stage 3) is >= 0.95 almost
//     everywhere, so the consistency check is what removes the outliers.
//
// Network size: on CUDA the camera's size cropped to multiples of 32
// (640x480 stays 640x480); on the CPU (the fallback) the camera is scaled
// to cover cpu_width x cpu_height and centre-cropped to it, intrinsics
// adjusted. Default 160x128, the size the committed CPU weights were trained
// at (640x480 -> scale 4/15 -> 171x128 -> 5 columns off the left, 6 off the
// right); 320x224 (scale 0.5, 8 rows off top and bottom) is 4x the work and,
// with those weights, less accurate. Both sizes must be multiples of 32.
//
// Builds without LibTorch: CvaMvsNetAvailable() is then false and
// MvsEngine::Create fails with a message saying so.
#pragma once

#include <memory>
#include <mutex>
#include <string>

#include "tandem/common/camera.h"
#include "tandem/common/image.h"
#include "tandem/common/status.h"
#include "tandem/service/depth_source.h"

namespace tandem::service {

/// The committed default weights, relative to the repository root (or
/// TANDEM_SOURCE_DIR at build time; see DefaultMvsWeightsPath): on CUDA the
/// GPU-trained 640x480 weights, on the CPU (reduced resolution, 160x128 by
/// default) the weights trained at 160x128, which are better at that size
/// (held-out a1 76.8 % against 46.6 % for the 640x480 weights; see
/// server/mvs/README.md).
inline constexpr char kDefaultCudaMvsWeightsRelativePath[] =
    "server/mvs/weights/cva_mvsnet_gpu640x480_seed1_step3000.safetensors";
inline constexpr char kDefaultCpuMvsWeightsRelativePath[] =
    "server/mvs/weights/cva_mvsnet_cpu160x128_seed1_step1274.safetensors";

struct MvsDepthOptions {
  /// Weight file (server/mvs weight_file.h format). Empty: DefaultMvsWeightsPath(device).
  std::string weights_path;
  /// "auto" (CUDA when LibTorch has CUDA and a GPU is present, else CPU),
  /// "cpu", "cuda", "cuda:N".
  std::string device = "auto";
  /// Network input size on the CPU (multiples of 32).
  int cpu_width = 160, cpu_height = 128;
  /// Network input size on CUDA; 0 = the camera size cropped to multiples of 32.
  int cuda_width = 0, cuda_height = 0;
  /// Reference + sources per window, >= 2 (TANDEM: 7); smaller windows use all members.
  int num_views = 7;
  /// CUDA only: half-precision network (fp32 geometry and regression).
  bool cuda_fp16 = true;
  double depth_min_m = 0.01;           ///< DepthRangeRule minimum
  double initial_sparse_factor = 10.0;  ///< first d_max = this x mean sparse depth
  double follow_factor = 1.5;           ///< later d_max = this x previous predicted maximum
  /// Used as the mean sparse depth when the client sent none (0 = such a
  /// window is an error naming the keyframe).
  double fallback_mean_sparse_depth = 0.0;
  Status Validate() const;  ///< names the field
};

/// Whether this build has CVA-MVSNet (LibTorch).
bool CvaMvsNetAvailable();
/// The device MvsDepthOptions::device names: "auto" -> "cuda:0" when
/// LibTorch has CUDA and a GPU is present, else "cpu"; "cuda" -> "cuda:0";
/// "cpu" and "cuda:N" as they are.
std::string ResolveMvsDevice(const std::string& device);
/// The default weight file for a device ("cpu" or "cuda[:N]"):
/// $TANDEM_MVS_WEIGHTS if set, else the committed file for that device under
/// the build's source directory, else its relative path.
std::string DefaultMvsWeightsPath(const std::string& device);

/// Network size and intrinsics for a camera: scale s, then a centred crop.
struct MvsResampling {
  PinholeCamera camera;  ///< of the network input
  double scale = 1.0;
  int crop_x = 0, crop_y = 0;  ///< pixels cropped left / top after scaling
};
/// Scales `camera` to cover width x height and crops to it (centred).
StatusOr<MvsResampling> ComputeMvsResampling(const PinholeCamera& camera, int width, int height);
/// The image resampled as `r` says (bilinear; box filter when downscaling by 2).
ImageRgb ResampleImage(const ImageRgb& image, const MvsResampling& r);

/// The network, shared by all sessions of a server (thread-safe).
class MvsEngine {
 public:
  static StatusOr<std::shared_ptr<MvsEngine>> Create(const MvsDepthOptions& options);
  ~MvsEngine();
  const MvsDepthOptions& options() const { return options_; }
  /// "cpu" or "cuda:N".
  const std::string& device() const { return device_; }
  bool on_cuda() const { return device_ != "cpu"; }
  /// A line for logs: device, precision, weights, sizes.
  std::string Describe() const;
  /// On CUDA: the GPU memory the engine made LibTorch's caching allocator
  /// take from the driver on its device while it was built and warmed up
  /// (weights, workspaces, CUDA-graph pools), measured at Create; 0 on the
  /// CPU or where the allocator does not report it.
  uint64_t gpu_bytes() const { return gpu_bytes_; }
  /// On CUDA: the bytes of one keyframe's cached features at the warm-up
  /// size (measured at Create); 0 on the CPU or where not reported.
  uint64_t feature_bytes() const { return feature_bytes_; }
  /// The network input for a camera (as configured for this device).
  StatusOr<MvsResampling> ResamplingFor(const PinholeCamera& camera) const;

  struct Impl;
  Impl& impl() { return *impl_; }

 private:
  MvsEngine() = default;
  /// On CUDA: one pass of the feature network and of every view count at
  /// the configured size, so cuDNN's algorithm search and the CUDA-graph
  /// captures happen at start, not in a session's first windows.
  Status WarmUp();
  MvsDepthOptions options_;
  std::string device_;
  uint64_t gpu_bytes_ = 0, feature_bytes_ = 0;
  std::unique_ptr<Impl> impl_;
};

/// One session's CVA-MVSNet depth (see the top of this file).
class CvaMvsNetDepthSource final : public DepthSource {
 public:
  /// Fails when the camera cannot be resampled to the network size.
  static StatusOr<std::unique_ptr<CvaMvsNetDepthSource>> Create(std::shared_ptr<MvsEngine> engine,
                                                                const PinholeCamera& camera);
  ~CvaMvsNetDepthSource() override;
  const char* name() const override { return "cva_mvsnet"; }
  StatusOr<WindowDepth> Estimate(const KeyframeWindow& window) override;
  Status OnKeyframe(const WindowKeyframe& keyframe) override;
  void Forget(uint64_t keyframe_id) override;
  size_t min_window_size() const override { return 2; }
  size_t num_cached_features() const;
  const MvsResampling& resampling() const { return resampling_; }

  struct State;

 private:
  CvaMvsNetDepthSource() = default;
  std::shared_ptr<MvsEngine> engine_;
  MvsResampling resampling_;
  std::unique_ptr<State> state_;
};

}  // namespace tandem::service
