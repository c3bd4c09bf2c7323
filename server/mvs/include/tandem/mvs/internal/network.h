// CVA-MVSNet as LibTorch modules (internal: includes torch/torch.h; only the
// mvs library's sources include it).
//
// Layers (k kernel, s stride, p padding; "BN" = batch norm + ReLU, stored
// separately or folded into the convolution's weight and bias):
//
// Feature network (2D, shared by all views; C = 8):
//   conv0_0  3 -> C    k3 s1 p1 BN      conv0_1  C -> C    k3 s1 p1 BN   -> f3 (1/1)
//   conv1_0  C -> 2C   k5 s2 p2 BN      conv1_1,2 2C -> 2C k3 s1 p1 BN   -> f2 (1/2)
//   conv2_0  2C -> 4C  k5 s2 p2 BN      conv2_1,2 4C -> 4C k3 s1 p1 BN   -> f1 (1/4)
//   out1     4C -> 4C  k1, no bias                         stage-1 features = out1(f1)
//   skip2    2C -> 4C  k1 + bias        i2 = up2(f1) + skip2(f2);  stage 2 = out2(i2)
//   out2     4C -> 2C  k3 p1, no bias
//   skip3    C -> 4C   k1 + bias        i3 = up2(i2) + skip3(f3);  stage 3 = out3(i3)
//   out3     4C -> C   k3 p1, no bias                     (up2: nearest, x2)
//
// View aggregation (3D, per stage, Cf = feature channels 32/16/8):
//   conv0 Cf -> 1 k1 + bias BN,  conv1 1 -> 1 k1 + bias BN;  W = conv1(conv0(d)),
//   d = (V_i - V_ref)^2.
//
// Cost regularisation, a 3D U-Net (per stage; B = 8; "s2*" is stride
// (1, 2, 2) when the stage has 4 planes, else 2; output padding likewise):
//   conv0  Cf -> B  k3 s1 p1 BN                                  -> c0
//   conv1  B -> 2B  k3 s2 p1 BN,  conv2 2B -> 2B k3 s1 p1 BN     -> c2
//   conv3  2B -> 4B k3 s2 p1 BN,  conv4 4B -> 4B k3 s1 p1 BN     -> c4
//   conv5  4B -> 8B k3 s2* p1 BN, conv6 8B -> 8B k3 s1 p1 BN
//   deconv7  8B -> 4B transposed k3 s2* p1 op1* BN, no bias;  x = c4 + deconv7
//   deconv9  4B -> 2B transposed k3 s2 p1 op1 BN, no bias;    x = c2 + deconv9
//   deconv11 2B -> B  transposed k3 s2 p1 op1 BN, no bias;    x = c0 + deconv11
//   prob   B -> 1   k3 s1 p1, no bias, no ReLU               -> logits (1, D, H, W)
#pragma once

#include <array>
#include <functional>
#include <map>
#include <string>
#include <utility>
#include <vector>

#include <torch/torch.h>

#include "tandem/mvs/cva_mvsnet.h"
#include "tandem/mvs/mvs_options.h"

namespace tandem::mvs {

struct MvsWeights::Impl {
  std::map<std::string, torch::Tensor> tensors;  // CPU, float32
};

struct MvsFeatures::Impl {
  std::array<torch::Tensor, kNumStages> stages;  // (1, C_s, H_s, W_s) on the device
  int width = 0, height = 0;
};

namespace internal {

/// What one convolution layer is; the importer matches the authors' layers
/// against it.
struct ConvSpec {
  int dims = 2;  // 2 or 3 spatial dimensions
  int64_t in = 0, out = 0;
  std::vector<int64_t> kernel, stride, padding, output_padding;
  bool transposed = false;
  bool bias = false;        // its own bias (besides a batch norm's)
  bool batch_norm = false;  // followed by batch norm
  bool relu = false;        // followed by ReLU

  /// (out, in, k...) or, transposed, (in, out, k...).
  std::vector<int64_t> WeightShape() const;
  std::string Describe() const;
};

ConvSpec Conv2dSpec(int64_t in, int64_t out, int64_t k, int64_t s, int64_t p, bool bias, bool bn);
ConvSpec Conv3dSpec(int64_t in, int64_t out, int64_t k, std::vector<int64_t> s, int64_t p, bool bias, bool bn);
ConvSpec Deconv3dSpec(int64_t in, int64_t out, std::vector<int64_t> s, std::vector<int64_t> output_padding);

/// Batch-norm statistics and affine parameters of one layer.
class BatchNormImpl : public torch::nn::Module {
 public:
  explicit BatchNormImpl(int64_t channels);
  torch::Tensor weight, bias, running_mean, running_var;
  double eps = 1e-5;
  double momentum = 0.1;
};
TORCH_MODULE(BatchNorm);

/// Convolution [+ batch norm] [+ ReLU].
class ConvUnitImpl : public torch::nn::Module {
 public:
  explicit ConvUnitImpl(ConvSpec spec);
  torch::Tensor forward(torch::Tensor x);

  const ConvSpec& spec() const { return spec_; }
  bool has_batch_norm() const { return !bn_.is_empty(); }
  /// Folds the batch norm (eval statistics) into weight and bias.
  void FoldBatchNorm();
  /// Replaces the batch norm by an own bias (for weights that were folded
  /// elsewhere); weight and bias are set after this.
  void DropBatchNorm();
  /// Stores the weight channels-last (NHWC / NDHWC) for cuDNN.
  void ToChannelsLast();
  /// Inference on CUDA: a convolution followed by ReLU (no batch norm left,
  /// not transposed) runs as one cuDNN call, convolution + bias + ReLU
  /// (aten::cudnn_convolution_relu, the operator the authors' CUDA export
  /// was frozen to). Without autograd only; other layers are unaffected.
  void UseFusedConvRelu(bool on) { fused_relu_ = on; }
  torch::Tensor& weight() { return weight_; }
  /// Undefined when the layer has no bias.
  torch::Tensor& bias() { return bias_; }
  BatchNorm& bn() { return bn_; }

 private:
  void EnsureBias();
  ConvSpec spec_;
  torch::Tensor weight_, bias_;
  BatchNorm bn_{nullptr};
  bool fused_relu_ = false;
};
TORCH_MODULE(ConvUnit);

/// A named layer of the network.
using NamedLayer = std::pair<std::string, ConvUnit>;

/// Sees intermediate tensors of a forward pass by name (tests and
/// diagnostics: e.g. that the values the FP16 path stores fit half precision).
using TensorObserver = std::function<void(const std::string& name, const torch::Tensor& value)>;

class FeatureNetImpl : public torch::nn::Module {
 public:
  explicit FeatureNetImpl(int64_t base_channels = 8);
  /// x (N, 3, H, W) RGB in [0, 1] -> features of stages 1, 2, 3. `observer`
  /// (may be null) sees every layer's output ("feature.conv0_0", ...) and
  /// the two sums ("feature.i2", "feature.i3").
  std::array<torch::Tensor, kNumStages> forward(const torch::Tensor& x, const TensorObserver* observer = nullptr);
  std::vector<NamedLayer> Layers() const;
  bool channels_last = false;  ///< see CvaMvsNetModuleImpl::FeaturesToChannelsLast

 private:
  ConvUnit conv0_0, conv0_1, conv1_0, conv1_1, conv1_2, conv2_0, conv2_1, conv2_2;
  ConvUnit out1, skip2, out2, skip3, out3;
};
TORCH_MODULE(FeatureNet);

class ViewAggregationNetImpl : public torch::nn::Module {
 public:
  explicit ViewAggregationNetImpl(int64_t feature_channels);
  /// (N, Cf, D, H, W) squared differences -> (N, 1, D, H, W) weights >= 0.
  torch::Tensor forward(const torch::Tensor& squared_difference);
  std::vector<NamedLayer> Layers() const;

 private:
  ConvUnit conv0, conv1;
};
TORCH_MODULE(ViewAggregationNet);

class CostRegNetImpl : public torch::nn::Module {
 public:
  CostRegNetImpl(int64_t in_channels, int64_t base_channels, bool four_planes);
  /// (N, Cf, D, H, W) cost -> (N, 1, D, H, W) logits. `observer` (may be
  /// null) sees every layer's output as `prefix + layer name`.
  torch::Tensor forward(const torch::Tensor& cost, const TensorObserver* observer = nullptr,
                        const std::string& prefix = "");
  std::vector<NamedLayer> Layers() const;

 private:
  ConvUnit conv0, conv1, conv2, conv3, conv4, conv5, conv6, deconv7, deconv9, deconv11, prob;
};
TORCH_MODULE(CostRegNet);

/// One cascade stage's learned parts.
class StageNetImpl : public torch::nn::Module {
 public:
  StageNetImpl(int64_t feature_channels, int planes, bool view_aggregation);
  ViewAggregationNet aggregation{nullptr};  // null without view aggregation
  CostRegNet regularization{nullptr};
};
TORCH_MODULE(StageNet);

/// Geometry of one window for the cost-volume step.
struct WindowGeometry {
  /// Per stage: (V - 1, 3, 4) float; row-major [A | b] maps a reference
  /// pixel (x, y) at depth d to the homogeneous source pixel A (x, y, 1) d + b.
  std::array<torch::Tensor, kNumStages> ref_to_src;
  torch::Tensor depth_min, depth_max;  // (1,) float
};

struct StageResult {
  torch::Tensor depth;       // (1, H_s, W_s)
  torch::Tensor confidence;  // (1, H_s, W_s)
};

/// Powers of two by which the FP16 path scales the features of stages 1-3
/// (see CvaMvsNetModuleImpl::ScaleStageFeatures). Unscaled, on a rendered
/// 320x256 window, the stage-3 features reach 182 (authors' weights) and 235
/// (the project's), their squared differences 5.8e4 and 4.5e4, and the
/// weighted sums over six source views 1.9e5 and 4.2e6: beyond half
/// precision's 65504, so the cost became inf and the 3D U-Net's output NaN.
/// tests/mvs/half_range_test.cpp checks on the CPU that with these scales
/// every value the FP16 path stores keeps a margin of 8x to 65504.
inline constexpr std::array<double, kNumStages> kHalfPrecisionFeatureScale = {1.0, 0.125, 0.03125};

/// The whole network.
class CvaMvsNetModuleImpl : public torch::nn::Module {
 public:
  explicit CvaMvsNetModuleImpl(const MvsOptions& options);
  /// `features[v][s]`: (1, C_s, H_s, W_s) of view v (reference first).
  std::array<StageResult, kNumStages> PredictDepth(const std::vector<std::array<torch::Tensor, kNumStages>>& features,
                                                   const WindowGeometry& geometry);
  /// `views[s]`: (V, C_s, H_s, W_s), the reference first (the feature
  /// network's output for a batch of views, no copy). `observer` (may be
  /// null) sees "stageN.features", ".squared", ".weighted" (1 + W) * squared,
  /// ".cost_sum" (before the division by n - 1), ".cost", the U-Net's layers
  /// (".regularization.convK") and ".logits".
  std::array<StageResult, kNumStages> PredictDepth(const std::array<torch::Tensor, kNumStages>& views,
                                                   const WindowGeometry& geometry,
                                                   const TensorObserver* observer = nullptr);
  /// Every layer, named by its module path ("stage2.regularization.conv5").
  std::vector<NamedLayer> Layers() const;
  void FoldBatchNorm();
  /// Multiplies stage s's features by `scale[s]` (its output layer has no
  /// bias) and the first convolution of its view aggregation and of its 3D
  /// U-Net by 1 / scale[s]^2 (the cost is quadratic in the features): the
  /// same function, with the cost volume's values moved by scale^2. Powers of
  /// two make it exact. For inference only (training would see other
  /// gradients); the FP16 path uses kHalfPrecisionFeatureScale.
  void ScaleStageFeatures(const std::array<double, kNumStages>& scale);
  /// Cost volumes and 3D U-Net weights channels-last from now on.
  void ToChannelsLast();
  /// The feature network's weights and activations channels-last (NHWC);
  /// its outputs stay NCHW.
  void FeaturesToChannelsLast();
  /// ConvUnit::UseFusedConvRelu on every layer.
  void UseFusedConvRelu(bool on);
  const MvsOptions& options() const { return options_; }

  FeatureNet feature{nullptr};
  std::array<StageNet, kNumStages> stages{StageNet{nullptr}, StageNet{nullptr}, StageNet{nullptr}};

 private:
  MvsOptions options_;
  bool channels_last_ = false;
};
TORCH_MODULE(CvaMvsNetModule);

// ---- The stages' fixed operations (exposed for tests) ----------------------

/// (1, D, H, W) planes uniform in [min, max] and the interval (1,).
std::pair<torch::Tensor, torch::Tensor> UniformHypotheses(const torch::Tensor& depth_min,
                                                          const torch::Tensor& depth_max, int planes, int64_t height,
                                                          int64_t width);
/// (1, D, H, W) planes `interval` apart around `depth` (1, H, W): the lowest
/// at max(depth - D/2 interval, 0.001).
torch::Tensor AdaptiveHypotheses(const torch::Tensor& depth, const torch::Tensor& interval, int planes);
/// Source features (V, C, H, W) of V views sampled at the reference pixels'
/// projections for every hypothesis (1, D, H, W) through the views' maps
/// `ref_to_src` (V, 3, 4): (V, C, D, H, W) in the features' dtype; 0 outside
/// the image, behind the camera (z < 0.001) and where the projection is not
/// finite. The projection is computed in float32 (hypotheses' dtype).
torch::Tensor WarpFeatures(const torch::Tensor& src_features, const torch::Tensor& hypotheses,
                           const torch::Tensor& ref_to_src);
/// Softmax over the planes of (1, D, H, W) logits: the expected depth and the
/// probability of planes [i-1, i+2] around the expected plane index i.
StageResult RegressDepth(const torch::Tensor& logits, const torch::Tensor& hypotheses);
/// Sets depth and confidence to 0 at the `percentage` % of pixels with the
/// largest local discontinuity (the 15th smallest of the 25 absolute depth
/// differences to the 5x5 neighbourhood).
void FilterEdges(StageResult* result, double percentage);

/// The (V - 1, 3, 4) reference-pixel -> source-pixel maps of one stage, for
/// intrinsics K_stage shared by all views. `T_world_cam[0]` is the reference.
torch::Tensor RefToSourceMaps(const Eigen::Matrix3d& K_stage, const std::vector<SE3>& T_world_cam);
/// Stage intrinsics: the first two rows of K scaled by 1/4, 1/2, 1.
Eigen::Matrix3d StageIntrinsics(const PinholeCamera& camera, int stage);

/// Window images as (V, 3, H, W) float RGB in [0, 1], reference first, and
/// the poses in the same order.
torch::Tensor ImagesToTensor(const std::vector<const ImageRgb*>& images);
/// The window's views with the reference first, the others in order.
std::vector<int> ViewOrder(const MvsWindow& window);

/// Copies a (1, H, W) tensor into an image.
ImageF TensorToImage(const torch::Tensor& t);

/// Window images on `device` as (V, 3, H, W) RGB in [0, 1] of `dtype`: the
/// 8-bit pixels travel (pinned, asynchronously on CUDA) and are converted
/// there.
torch::Tensor UploadImages(const std::vector<const ImageRgb*>& images, torch::Device device,
                           torch::ScalarType dtype);
/// The 8-bit pixels of `images` as a host tensor (V, H, W, 3), pinned if
/// asked (for an asynchronous copy to the device).
torch::Tensor HostPixels(const std::vector<const ImageRgb*>& images, bool pinned);
/// (V, H, W, 3) uint8 on the device -> (V, 3, H, W) RGB in [0, 1] of `dtype`.
torch::Tensor PixelsToInput(const torch::Tensor& pixels, torch::ScalarType dtype);

/// The window's geometry on `device` in one (pinned, asynchronous) copy.
/// `T_world_cam[0]` is the reference.
WindowGeometry UploadGeometry(const PinholeCamera& camera, const std::vector<SE3>& T_world_cam, double depth_min_m,
                              double depth_max_m, torch::Device device);
/// The packed geometry (3 (V - 1) 12 + 2 floats: the stages' maps, then
/// depth min and max) on the host, pinned if asked.
torch::Tensor HostGeometry(const PinholeCamera& camera, const std::vector<SE3>& T_world_cam, double depth_min_m,
                           double depth_max_m, bool pinned);
/// Views of a packed geometry tensor (on any device) for `num_views` views.
WindowGeometry GeometryViews(const torch::Tensor& packed, int64_t num_views);

/// (2, H, W) float32: depth and confidence of a stage (batch 1).
torch::Tensor StackOutput(const StageResult& result);
/// Depth and confidence (1, H, W) of a stage copied to the host in one
/// transfer (the only wait for the device in a window).
MvsOutput DownloadOutput(const StageResult& result);
/// The same for a StackOutput() tensor.
MvsOutput DownloadOutput(const torch::Tensor& stacked);

/// "2x3x4", or "scalar".
std::string ShapeString(const torch::Tensor& t);
/// Copies named weights into the module: every layer's tensors must be
/// present with its shape (a layer with a bias and no batch-norm tensors
/// takes folded weights) and no tensor may be left over; errors name the
/// tensor.
Status LoadWeights(CvaMvsNetModule& module, const MvsWeights::Impl& weights);
/// The module's parameters and buffers as float32 CPU copies.
MvsWeights ModuleWeights(const CvaMvsNetModule& module);

/// Parses options.device ("cuda" becomes "cuda:0").
StatusOr<torch::Device> ParseDevice(const std::string& device);

}  // namespace internal
}  // namespace tandem::mvs
