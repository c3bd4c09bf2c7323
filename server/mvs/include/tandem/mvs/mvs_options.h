// Options of CVA-MVSNet (TANDEM, Koestler et al. 2021): the cascade of three
// stages at 1/4, 1/2 and full resolution, their depth hypotheses, the window
// size and the view aggregation.
#pragma once

#include <array>
#include <string>

#include "tandem/common/status.h"

namespace tandem::mvs {

/// Number of cascade stages (1/4, 1/2, 1 of the image size).
inline constexpr int kNumStages = 3;

/// Arithmetic of inference. kFloat16 keeps the weights, features and cost
/// volumes in IEEE half precision and computes the geometry (projections),
/// the softmax over planes and the depth regression in float32; it needs a
/// CUDA device (LibTorch's CPU kernels have no fast half convolutions).
enum class MvsPrecision { kFloat32, kFloat16 };
const char* MvsPrecisionName(MvsPrecision precision);  ///< "fp32", "fp16"

struct MvsOptions {
  /// Depth planes per stage. Stage 1 spreads them uniformly over
  /// [depth_min, depth_max]; later stages place them around the upsampled
  /// depth of the previous stage, `interval_ratios[s]` times the stage-1
  /// interval apart. Each count is 4 or a multiple of 8 (the 3D U-Net halves
  /// the depth axis three times; with 4 planes its deepest level keeps the
  /// depth axis). The authors' released model: 48, 4, 4.
  std::array<int, kNumStages> planes_per_stage = {48, 4, 4};
  /// Plane spacing of each stage relative to stage 1's
  /// (depth_max - depth_min) / (planes_per_stage[0] - 1); [0] must be 1.
  std::array<double, kNumStages> interval_ratios = {1.0, 0.5, 0.25};
  /// Views per window (reference + sources), >= 2. TANDEM: 7.
  int num_views = 7;
  /// Learned per-voxel view weights (PVSNet-style): cost
  /// C = sum_i (1 + W_i) (V_i - V_ref)^2 / (n - 1). Off: the variance of the
  /// n feature volumes (MVSNet). Weights trained for one do not fit the other.
  bool view_aggregation = true;
  /// Edge filter of the authors' model: the share (percent, [0, 100)) of the
  /// reference pixels with the largest local depth discontinuity whose depth
  /// and confidence are set to 0. 0 keeps every pixel.
  double discard_percentage = 0.0;
  /// "cpu", "cuda" or "cuda:N" ("cuda" = device 0).
  std::string device = "cpu";
  /// Inference arithmetic (see MvsPrecision). Training always uses float32.
  MvsPrecision precision = MvsPrecision::kFloat32;
  /// CUDA only: let cuDNN time its convolution algorithms for each new input
  /// shape and keep the fastest (the first window of a new size is slow).
  /// This sets LibTorch's process-wide cuDNN flag when a network is created.
  bool cudnn_benchmark = true;
  /// CUDA only: keep the 3D cost volumes and weights channels-last (NDHWC),
  /// the layout cuDNN's tensor-core kernels prefer for half precision.
  bool channels_last = false;
  /// CUDA only: also run the 2D feature network channels-last (NHWC); its
  /// outputs are handed on in the usual layout (NCHW). Off by default until
  /// tandem_bench_mvs shows it faster (its "-clf" variant).
  bool channels_last_features = false;
  /// CUDA only (where LibTorch has CUDA graphs): capture each call's work
  /// for a given image size and view count once and replay it (one launch
  /// instead of a few hundred operator dispatches). Costs one capture per
  /// new size and keeps that size's working memory allocated.
  bool cuda_graphs = true;
  /// CUDA only: run each convolution that is followed by ReLU as one fused
  /// cuDNN convolution + bias + ReLU (aten::cudnn_convolution_relu, the
  /// operator the authors' CUDA export uses), inference only.
  bool fused_conv_relu = false;

  /// Ok, or InvalidArgument naming the offending field.
  Status Validate() const;
};

/// Images must have both sides divisible by this (the feature network
/// downsamples by 4 and the 3D U-Net by another 8 at stage 1).
inline constexpr int kImageSizeMultiple = 32;

}  // namespace tandem::mvs
