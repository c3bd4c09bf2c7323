// CVA-MVSNet: dense depth of a reference keyframe from a window of posed
// keyframes (TANDEM, Koestler et al., CoRL 2021), on LibTorch.
//
// Pipeline (details in mvs/internal/network.h):
//   1. Feature network, once per keyframe (cacheable): RGB in [0, 1] ->
//      features of 32, 16, 8 channels at 1/4, 1/2, 1 of the image size.
//   2. Per stage s: depth hypotheses (stage 1: planes uniform in
//      [depth_min, depth_max]; later: around the bilinearly upsampled depth of
//      stage s-1), plane-sweep warping of every source view's features to the
//      reference (homographies + bilinear grid sampling), cost
//      C = sum_i (1 + W_i) (V_i - V_ref)^2 / (n - 1) with view weights W_i from
//      the view-aggregation network, 3D U-Net regularisation, softmax over
//      depth, depth = expectation, confidence = probability of the 4 planes
//      around the expected plane.
//   3. The output is stage 3 (full resolution).
//
// Intrinsics of stage s are K with its first two rows scaled by 1/4, 1/2, 1:
// a stride-2 convolution's output pixel j is centred on input pixel 2j, so
// feature pixel j of stage 1 sees image pixel 4j (no half-pixel shift), as in
// the authors' training and C++ caller.
//
// Threading: a CvaMvsNet may be used from one thread at a time.
#pragma once

#include <memory>
#include <string>
#include <utility>
#include <vector>

#include "tandem/common/camera.h"
#include "tandem/common/geometry.h"
#include "tandem/common/image.h"
#include "tandem/common/status.h"
#include "tandem/mvs/mvs_options.h"

struct CUstream_st;  // CUDA's stream type (cudaStream_t is CUstream_st*)

namespace tandem::mvs {

/// A CUDA stream owned by the caller (a cudaStream_t), or null for the
/// device's current stream. Ignored on the CPU.
using CudaStream = CUstream_st*;

/// A window of keyframes, oldest first, sharing one pinhole camera.
struct MvsWindow {
  std::vector<ImageRgb> images;  ///< all camera-sized, sides divisible by 32
  std::vector<SE3> T_world_cam;  ///< one pose per image (camera -> world)
  PinholeCamera camera;          ///< intrinsics of the images
  double depth_min_m = 0.01;     ///< depth range of the scene, 0 < min < max
  double depth_max_m = 10.0;
  /// Which image is the reference; -1 = the second-newest (TANDEM's choice:
  /// it is seen from both sides). The others are the source views, in order.
  int reference_index = -1;

  /// The reference index after resolving -1.
  int ResolvedReference() const { return reference_index >= 0 ? reference_index : int(T_world_cam.size()) - 2; }
};

/// Depth (z along the optical axis, metres; 0 = no depth) and confidence in
/// [0, 1] of the reference view, at the image size.
struct MvsOutput {
  DepthMap depth;
  ImageF confidence;
};

/// Checks a window against options: view count, sizes (equal, matching the
/// camera, divisible by 32), finite poses with rotations, a valid camera and
/// depth range. The error names what is wrong.
Status ValidateWindow(const MvsWindow& window, const MvsOptions& options);

/// Trained parameters of CVA-MVSNet by name (opaque; holds tensors).
class MvsWeights {
 public:
  struct Impl;
  MvsWeights();
  explicit MvsWeights(std::shared_ptr<const Impl> impl);
  ~MvsWeights();
  MvsWeights(const MvsWeights&);
  MvsWeights& operator=(const MvsWeights&);

  /// Parameter names (the project's module paths, e.g.
  /// "stage1.regularization.conv0.weight"), sorted.
  std::vector<std::string> names() const;
  size_t num_tensors() const;
  /// Total number of scalars.
  size_t num_values() const;
  const Impl& impl() const { return *impl_; }

 private:
  std::shared_ptr<const Impl> impl_;
};

/// Reads the convolution and batch-norm constants of the authors' frozen
/// TorchScript export of CVA-MVSNet (tandem_cva_mvsnet_*.pt, CPU or CUDA
/// file; batch norm folded into the convolutions or not) and maps them onto
/// this project's network for `options` by structure: the module's
/// convolutions, in execution order, are matched to the project's layers of
/// the same kind (kernel shape, stride, padding, transposed or not); a
/// batch norm applied to a convolution's output is attached to that layer.
/// Every project layer must receive exactly one set of weights and every
/// constant convolution of the module must be used; otherwise the error names
/// the layer or tensor and the shapes that disagree (e.g. weights trained for
/// 4 planes at stage 2 do not fit options with 8).
StatusOr<MvsWeights> ImportTorchScriptWeights(const std::string& path, const MvsOptions& options = {});

/// Features of one keyframe for all stages (opaque; holds device tensors).
/// Compute once per keyframe with CvaMvsNet::ComputeFeatures and reuse them
/// in every window the keyframe belongs to.
class MvsFeatures {
 public:
  struct Impl;
  MvsFeatures();
  explicit MvsFeatures(std::shared_ptr<const Impl> impl);
  ~MvsFeatures();
  MvsFeatures(const MvsFeatures&);
  MvsFeatures& operator=(const MvsFeatures&);
  bool empty() const { return impl_ == nullptr; }
  int width() const;   ///< of the image they were computed from
  int height() const;
  const Impl& impl() const { return *impl_; }

 private:
  std::shared_ptr<const Impl> impl_;
};

/// The project's CVA-MVSNet (inference).
///
/// On CUDA every call is asynchronous on its stream up to its end: the
/// inputs travel in one pinned copy each (images as 8 bits, the window's
/// geometry as one small block), nothing inside waits for the device, and
/// the result comes back in one copy that waits for that stream alone. With
/// MvsPrecision::kFloat16 the network runs in half precision with the
/// geometry, softmax and depth regression in float32. With
/// MvsOptions::cuda_graphs each call (Predict, ComputeFeatures,
/// PredictFromFeatures) replays a CUDA graph captured for its image size and
/// view count: the first call of a size runs eagerly, then captures (slow,
/// once); later calls copy their inputs into the graph's static buffers and
/// launch it once.
class CvaMvsNet {
 public:
  /// A network with randomly initialised weights (for tests and training).
  static StatusOr<std::unique_ptr<CvaMvsNet>> Create(const MvsOptions& options);
  /// A network with the given weights (batch norm folded for inference).
  static StatusOr<std::unique_ptr<CvaMvsNet>> Create(const MvsOptions& options, const MvsWeights& weights);
  ~CvaMvsNet();

  const MvsOptions& options() const;

  /// Depth of the window's reference view (stage 3), on `stream`.
  StatusOr<MvsOutput> Predict(const MvsWindow& window, CudaStream stream = nullptr);

  /// Step 1 alone: features of one image (sides divisible by 32), left on
  /// the device; returns without waiting for it.
  StatusOr<MvsFeatures> ComputeFeatures(const ImageRgb& image, CudaStream stream = nullptr);
  /// Step 2 alone: `features[i]` belongs to `window.images[i]`; the window's
  /// images may be left empty (only poses, camera, range and reference are
  /// used). Features computed on another stream must be complete (e.g. that
  /// stream synchronised) before this call.
  StatusOr<MvsOutput> PredictFromFeatures(const MvsWindow& window, const std::vector<MvsFeatures>& features,
                                          CudaStream stream = nullptr);

  /// The network's parameters in float32 as it was built from them (batch
  /// norm folded where weights were given; before FP16's rounding and
  /// feature scaling), e.g. to compare with imported ones, or to save.
  MvsWeights weights() const;

  /// GPU time (ms) of each part of one eager Predict of `window`, in
  /// execution order, measured with CUDA events recorded between the
  /// network's parts (each feature layer; per stage: ".features" = the
  /// previous stage's regression and upsampling, ".squared" = hypotheses,
  /// warping and squared differences, ".weighted" = view aggregation,
  /// ".cost_sum", ".cost", each 3D U-Net layer, ".logits"; "download" = the
  /// last regression and the copy to the host). CUDA only: what to speed up.
  StatusOr<std::vector<std::pair<std::string, double>>> ProfileWindow(const MvsWindow& window,
                                                                      CudaStream stream = nullptr);

  /// "on" when calls replay CUDA graphs (MvsOptions::cuda_graphs), else
  /// "off (why)", including a capture that failed (the calls then run
  /// eagerly).
  std::string CudaGraphState() const;

  struct Impl;

 private:
  explicit CvaMvsNet(std::unique_ptr<Impl> impl);
  std::unique_ptr<Impl> impl_;
};

}  // namespace tandem::mvs
