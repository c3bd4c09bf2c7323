#include "tandem/mvs/internal/network.h"

#include <cmath>
#include <cstring>
#include <sstream>

namespace tandem::mvs::internal {
namespace F = torch::nn::functional;

namespace {

std::string Join(const std::vector<int64_t>& v) {
  std::ostringstream s;
  for (size_t i = 0; i < v.size(); ++i) s << (i ? "x" : "") << v[i];
  return s.str();
}

std::vector<int64_t> Repeat(int dims, int64_t v) { return std::vector<int64_t>(size_t(dims), v); }

}  // namespace

std::vector<int64_t> ConvSpec::WeightShape() const {
  std::vector<int64_t> shape = transposed ? std::vector<int64_t>{in, out} : std::vector<int64_t>{out, in};
  shape.insert(shape.end(), kernel.begin(), kernel.end());
  return shape;
}

std::string ConvSpec::Describe() const {
  std::ostringstream s;
  s << (transposed ? "transposed " : "") << dims << "D conv " << in << "->" << out << " weight " << Join(WeightShape())
    << " stride " << Join(stride) << " padding " << Join(padding);
  if (transposed) s << " output padding " << Join(output_padding);
  s << (bias ? " +bias" : "") << (batch_norm ? " +batch norm" : "");
  return s.str();
}

ConvSpec Conv2dSpec(int64_t in, int64_t out, int64_t k, int64_t s, int64_t p, bool bias, bool bn) {
  ConvSpec c;
  c.dims = 2;
  c.in = in;
  c.out = out;
  c.kernel = Repeat(2, k);
  c.stride = Repeat(2, s);
  c.padding = Repeat(2, p);
  c.output_padding = Repeat(2, 0);
  c.bias = bias;
  c.batch_norm = bn;
  c.relu = bn;
  return c;
}

ConvSpec Conv3dSpec(int64_t in, int64_t out, int64_t k, std::vector<int64_t> s, int64_t p, bool bias, bool bn) {
  ConvSpec c;
  c.dims = 3;
  c.in = in;
  c.out = out;
  c.kernel = Repeat(3, k);
  c.stride = std::move(s);
  c.padding = Repeat(3, p);
  c.output_padding = Repeat(3, 0);
  c.bias = bias;
  c.batch_norm = bn;
  c.relu = bn;
  return c;
}

ConvSpec Deconv3dSpec(int64_t in, int64_t out, std::vector<int64_t> s, std::vector<int64_t> output_padding) {
  ConvSpec c = Conv3dSpec(in, out, 3, std::move(s), 1, false, true);
  c.transposed = true;
  c.output_padding = std::move(output_padding);
  return c;
}

// ---- BatchNorm / ConvUnit ---------------------------------------------------

BatchNormImpl::BatchNormImpl(int64_t channels) {
  weight = register_parameter("weight", torch::ones({channels}));
  bias = register_parameter("bias", torch::zeros({channels}));
  running_mean = register_buffer("running_mean", torch::zeros({channels}));
  running_var = register_buffer("running_var", torch::ones({channels}));
}

ConvUnitImpl::ConvUnitImpl(ConvSpec spec) : spec_(std::move(spec)) {
  weight_ = register_parameter("weight", torch::empty(spec_.WeightShape()));
  // PyTorch's default initialisation of convolutions.
  torch::nn::init::kaiming_uniform_(weight_, std::sqrt(5.0));
  if (spec_.bias) {
    const int64_t fan_in = weight_.size(1) * weight_[0][0].numel();
    const double bound = 1.0 / std::sqrt(double(fan_in));
    bias_ = register_parameter("bias", torch::empty({spec_.out}).uniform_(-bound, bound));
  }
  if (spec_.batch_norm) bn_ = register_module("bn", BatchNorm(spec_.out));
}

void ConvUnitImpl::EnsureBias() {
  if (!bias_.defined()) bias_ = register_parameter("bias", torch::zeros({spec_.out}, weight_.options()));
}

void ConvUnitImpl::DropBatchNorm() {
  if (bn_.is_empty()) return;
  unregister_module("bn");
  bn_ = nullptr;
  EnsureBias();
}

void ConvUnitImpl::FoldBatchNorm() {
  if (bn_.is_empty()) return;
  torch::NoGradGuard no_grad;
  // y = gamma (conv(x) + b - mean) / sqrt(var + eps) + beta, per output channel.
  const torch::Tensor scale = bn_->weight / torch::sqrt(bn_->running_var + bn_->eps);
  const torch::Tensor shift = bn_->bias - bn_->running_mean * scale;
  std::vector<int64_t> view(size_t(weight_.dim()), 1);
  const int channel_axis = spec_.transposed ? 1 : 0;  // the output channels
  view[size_t(channel_axis)] = spec_.out;
  const torch::Tensor new_weight = weight_ * scale.view(view);
  const torch::Tensor new_bias = bias_.defined() ? bias_ * scale + shift : shift;
  DropBatchNorm();
  weight_.copy_(new_weight);
  bias_.copy_(new_bias);
}

void ConvUnitImpl::ToChannelsLast() {
  torch::NoGradGuard no_grad;
  const auto format = spec_.dims == 3 ? at::MemoryFormat::ChannelsLast3d : at::MemoryFormat::ChannelsLast;
  weight_.set_data(weight_.contiguous(format));
}

torch::Tensor ConvUnitImpl::forward(torch::Tensor x) {
  if (fused_relu_ && spec_.relu && !spec_.transposed && bn_.is_empty() && x.is_cuda() &&
      !torch::GradMode::is_enabled()) {
    return at::cudnn_convolution_relu(x, weight_, bias_, spec_.stride, spec_.padding, Repeat(spec_.dims, 1),
                                      /*groups=*/1);
  }
  if (spec_.dims == 2) {
    x = torch::conv2d(x, weight_, bias_, spec_.stride, spec_.padding);
  } else if (spec_.transposed) {
    x = torch::conv_transpose3d(x, weight_, bias_, spec_.stride, spec_.padding, spec_.output_padding);
  } else {
    x = torch::conv3d(x, weight_, bias_, spec_.stride, spec_.padding);
  }
  if (!bn_.is_empty()) {
    x = torch::batch_norm(x, bn_->weight, bn_->bias, bn_->running_mean, bn_->running_var, is_training(),
                          bn_->momentum, bn_->eps, /*cudnn_enabled=*/true);
  }
  if (spec_.relu) x = torch::relu_(x);  // in place: neither conv nor batch norm backward needs x
  return x;
}

// ---- Feature network --------------------------------------------------------

FeatureNetImpl::FeatureNetImpl(int64_t c)
    : conv0_0(Conv2dSpec(3, c, 3, 1, 1, false, true)),
      conv0_1(Conv2dSpec(c, c, 3, 1, 1, false, true)),
      conv1_0(Conv2dSpec(c, 2 * c, 5, 2, 2, false, true)),
      conv1_1(Conv2dSpec(2 * c, 2 * c, 3, 1, 1, false, true)),
      conv1_2(Conv2dSpec(2 * c, 2 * c, 3, 1, 1, false, true)),
      conv2_0(Conv2dSpec(2 * c, 4 * c, 5, 2, 2, false, true)),
      conv2_1(Conv2dSpec(4 * c, 4 * c, 3, 1, 1, false, true)),
      conv2_2(Conv2dSpec(4 * c, 4 * c, 3, 1, 1, false, true)),
      out1(Conv2dSpec(4 * c, 4 * c, 1, 1, 0, false, false)),
      skip2(Conv2dSpec(2 * c, 4 * c, 1, 1, 0, true, false)),
      out2(Conv2dSpec(4 * c, 2 * c, 3, 1, 1, false, false)),
      skip3(Conv2dSpec(c, 4 * c, 1, 1, 0, true, false)),
      out3(Conv2dSpec(4 * c, c, 3, 1, 1, false, false)) {
  for (auto& [name, layer] : Layers()) register_module(name, layer);
}

std::vector<NamedLayer> FeatureNetImpl::Layers() const {
  return {{"conv0_0", conv0_0}, {"conv0_1", conv0_1}, {"conv1_0", conv1_0}, {"conv1_1", conv1_1},
          {"conv1_2", conv1_2}, {"conv2_0", conv2_0}, {"conv2_1", conv2_1}, {"conv2_2", conv2_2},
          {"out1", out1},       {"skip2", skip2},     {"out2", out2},       {"skip3", skip3},
          {"out3", out3}};
}

std::array<torch::Tensor, kNumStages> FeatureNetImpl::forward(const torch::Tensor& x, const TensorObserver* observer) {
  auto run = [&](ConvUnit& layer, const char* name, const torch::Tensor& in) {
    torch::Tensor y = layer(in);
    if (observer) (*observer)(std::string("feature.") + name, y);
    return y;
  };
  const torch::Tensor input = channels_last ? x.contiguous(at::MemoryFormat::ChannelsLast) : x;
  const torch::Tensor f3 = run(conv0_1, "conv0_1", run(conv0_0, "conv0_0", input));
  const torch::Tensor f2 = run(conv1_2, "conv1_2", run(conv1_1, "conv1_1", run(conv1_0, "conv1_0", f3)));
  const torch::Tensor f1 = run(conv2_2, "conv2_2", run(conv2_1, "conv2_1", run(conv2_0, "conv2_0", f2)));
  auto up2 = [](const torch::Tensor& t) {
    return F::interpolate(t, F::InterpolateFuncOptions()
                                 .size(std::vector<int64_t>{2 * t.size(2), 2 * t.size(3)})
                                 .mode(torch::kNearest));
  };
  const torch::Tensor i2 = up2(f1) + run(skip2, "skip2", f2);
  if (observer) (*observer)("feature.i2", i2);
  const torch::Tensor i3 = up2(i2) + run(skip3, "skip3", f3);
  if (observer) (*observer)("feature.i3", i3);
  if (!channels_last) return {run(out1, "out1", f1), run(out2, "out2", i2), run(out3, "out3", i3)};
  return {run(out1, "out1", f1).contiguous(), run(out2, "out2", i2).contiguous(), run(out3, "out3", i3).contiguous()};
}

// ---- View aggregation -------------------------------------------------------

ViewAggregationNetImpl::ViewAggregationNetImpl(int64_t cf)
    : conv0(Conv3dSpec(cf, 1, 1, {1, 1, 1}, 0, true, true)), conv1(Conv3dSpec(1, 1, 1, {1, 1, 1}, 0, true, true)) {
  for (auto& [name, layer] : Layers()) register_module(name, layer);
}

std::vector<NamedLayer> ViewAggregationNetImpl::Layers() const { return {{"conv0", conv0}, {"conv1", conv1}}; }

torch::Tensor ViewAggregationNetImpl::forward(const torch::Tensor& d) { return conv1(conv0(d)); }

// ---- Cost regularisation ----------------------------------------------------

namespace {
std::vector<int64_t> DeepStride(bool four) { return four ? std::vector<int64_t>{1, 2, 2} : std::vector<int64_t>{2, 2, 2}; }
std::vector<int64_t> DeepOutputPadding(bool four) {
  return four ? std::vector<int64_t>{0, 1, 1} : std::vector<int64_t>{1, 1, 1};
}
}  // namespace

CostRegNetImpl::CostRegNetImpl(int64_t cin, int64_t b, bool four)
    : conv0(Conv3dSpec(cin, b, 3, {1, 1, 1}, 1, false, true)),
      conv1(Conv3dSpec(b, 2 * b, 3, {2, 2, 2}, 1, false, true)),
      conv2(Conv3dSpec(2 * b, 2 * b, 3, {1, 1, 1}, 1, false, true)),
      conv3(Conv3dSpec(2 * b, 4 * b, 3, {2, 2, 2}, 1, false, true)),
      conv4(Conv3dSpec(4 * b, 4 * b, 3, {1, 1, 1}, 1, false, true)),
      conv5(Conv3dSpec(4 * b, 8 * b, 3, DeepStride(four), 1, false, true)),
      conv6(Conv3dSpec(8 * b, 8 * b, 3, {1, 1, 1}, 1, false, true)),
      deconv7(Deconv3dSpec(8 * b, 4 * b, DeepStride(four), DeepOutputPadding(four))),
      deconv9(Deconv3dSpec(4 * b, 2 * b, {2, 2, 2}, {1, 1, 1})),
      deconv11(Deconv3dSpec(2 * b, b, {2, 2, 2}, {1, 1, 1})),
      prob(Conv3dSpec(b, 1, 3, {1, 1, 1}, 1, false, false)) {
  for (auto& [name, layer] : Layers()) register_module(name, layer);
}

std::vector<NamedLayer> CostRegNetImpl::Layers() const {
  return {{"conv0", conv0}, {"conv1", conv1},     {"conv2", conv2},     {"conv3", conv3},
          {"conv4", conv4}, {"conv5", conv5},     {"conv6", conv6},     {"deconv7", deconv7},
          {"deconv9", deconv9}, {"deconv11", deconv11}, {"prob", prob}};
}

torch::Tensor CostRegNetImpl::forward(const torch::Tensor& cost, const TensorObserver* observer,
                                      const std::string& prefix) {
  auto run = [&](ConvUnit& layer, const char* name, const torch::Tensor& x) {
    torch::Tensor y = layer(x);
    if (observer) (*observer)(prefix + name, y);
    return y;
  };
  const torch::Tensor c0 = run(conv0, "conv0", cost);
  const torch::Tensor c2 = run(conv2, "conv2", run(conv1, "conv1", c0));
  const torch::Tensor c4 = run(conv4, "conv4", run(conv3, "conv3", c2));
  torch::Tensor x = run(conv6, "conv6", run(conv5, "conv5", c4));
  x = c4 + run(deconv7, "deconv7", x);
  x = c2 + run(deconv9, "deconv9", x);
  x = c0 + run(deconv11, "deconv11", x);
  return run(prob, "prob", x);
}

StageNetImpl::StageNetImpl(int64_t cf, int planes, bool view_aggregation) {
  if (view_aggregation) aggregation = register_module("aggregation", ViewAggregationNet(cf));
  regularization = register_module("regularization", CostRegNet(cf, 8, planes == 4));
}

// ---- Whole network ----------------------------------------------------------

namespace {
constexpr int64_t kFeatureBaseChannels = 8;
int64_t StageFeatureChannels(int stage) { return kFeatureBaseChannels << (kNumStages - 1 - stage); }
}  // namespace

CvaMvsNetModuleImpl::CvaMvsNetModuleImpl(const MvsOptions& options) : options_(options) {
  feature = register_module("feature", FeatureNet(kFeatureBaseChannels));
  for (int s = 0; s < kNumStages; ++s) {
    stages[size_t(s)] = register_module("stage" + std::to_string(s + 1),
                                        StageNet(StageFeatureChannels(s), options.planes_per_stage[size_t(s)],
                                                 options.view_aggregation));
  }
}

std::vector<NamedLayer> CvaMvsNetModuleImpl::Layers() const {
  std::vector<NamedLayer> layers;
  for (auto& [name, layer] : feature->Layers()) layers.emplace_back("feature." + name, layer);
  for (int s = 0; s < kNumStages; ++s) {
    const std::string prefix = "stage" + std::to_string(s + 1) + ".";
    const StageNet& stage = stages[size_t(s)];
    if (!stage->aggregation.is_empty()) {
      for (auto& [name, layer] : stage->aggregation->Layers()) layers.emplace_back(prefix + "aggregation." + name, layer);
    }
    for (auto& [name, layer] : stage->regularization->Layers()) {
      layers.emplace_back(prefix + "regularization." + name, layer);
    }
  }
  return layers;
}

void CvaMvsNetModuleImpl::FoldBatchNorm() {
  for (auto& [name, layer] : Layers()) layer->FoldBatchNorm();
}

void CvaMvsNetModuleImpl::ToChannelsLast() {
  torch::NoGradGuard no_grad;
  for (int s = 0; s < kNumStages; ++s) {
    for (auto& [name, layer] : stages[size_t(s)]->regularization->Layers()) layer->ToChannelsLast();
  }
  channels_last_ = true;
}

void CvaMvsNetModuleImpl::ScaleStageFeatures(const std::array<double, kNumStages>& scale) {
  torch::NoGradGuard no_grad;
  std::map<std::string, ConvUnit> layers;
  for (auto& [name, layer] : Layers()) layers.emplace(name, layer);
  for (int s = 0; s < kNumStages; ++s) {
    const double k = scale[size_t(s)];
    if (k == 1.0) continue;
    const std::string stage = "stage" + std::to_string(s + 1);
    // out1/out2/out3 have no bias: their output scales with their weight.
    layers.at("feature.out" + std::to_string(s + 1))->weight().mul_(k);
    // The first layer fed by the cost (or by the squared differences) sees
    // k^2 times its input; its weight takes 1 / k^2 so its output (and its
    // batch norm, if not folded) is unchanged.
    if (options_.view_aggregation) layers.at(stage + ".aggregation.conv0")->weight().div_(k * k);
    layers.at(stage + ".regularization.conv0")->weight().div_(k * k);
  }
}

void CvaMvsNetModuleImpl::UseFusedConvRelu(bool on) {
  for (auto& [name, layer] : Layers()) layer->UseFusedConvRelu(on);
}

void CvaMvsNetModuleImpl::FeaturesToChannelsLast() {
  torch::NoGradGuard no_grad;
  for (auto& [name, layer] : feature->Layers()) layer->ToChannelsLast();
  feature->channels_last = true;
}

std::array<StageResult, kNumStages> CvaMvsNetModuleImpl::PredictDepth(
    const std::vector<std::array<torch::Tensor, kNumStages>>& features, const WindowGeometry& geometry) {
  std::array<torch::Tensor, kNumStages> views;
  for (int s = 0; s < kNumStages; ++s) {
    std::vector<torch::Tensor> all;
    for (const auto& f : features) all.push_back(f[size_t(s)]);
    views[size_t(s)] = torch::cat(all, 0);
  }
  return PredictDepth(views, geometry);
}

std::array<StageResult, kNumStages> CvaMvsNetModuleImpl::PredictDepth(const std::array<torch::Tensor, kNumStages>& views,
                                                                      const WindowGeometry& geometry,
                                                                      const TensorObserver* observer) {
  const int64_t num_views = views[0].size(0);
  // Without autograd the big per-view volumes are updated in place.
  const bool in_place = !torch::GradMode::is_enabled();
  std::array<StageResult, kNumStages> results;
  torch::Tensor interval;
  for (int s = 0; s < kNumStages; ++s) {
    const std::string name = "stage" + std::to_string(s + 1);
    auto observe = [&](const char* what, const torch::Tensor& t) {
      if (observer) (*observer)(name + what, t);
    };
    const torch::Tensor& all_views = views[size_t(s)];
    observe(".features", all_views);
    const torch::Tensor ref = all_views.slice(0, 0, 1);
    const int planes = options_.planes_per_stage[size_t(s)];
    const int64_t height = ref.size(2), width = ref.size(3);
    torch::Tensor hypotheses;  // float32 whatever the features' precision
    if (s == 0) {
      std::tie(hypotheses, interval) =
          UniformHypotheses(geometry.depth_min, geometry.depth_max, planes, height, width);
    } else {
      const torch::Tensor previous = F::interpolate(results[size_t(s - 1)].depth.detach().unsqueeze(1),
                                                    F::InterpolateFuncOptions()
                                                        .size(std::vector<int64_t>{height, width})
                                                        .mode(torch::kBilinear)
                                                        .align_corners(false))
                                         .squeeze(1);
      hypotheses = AdaptiveHypotheses(previous, interval * options_.interval_ratios[size_t(s)], planes);
    }

    // All source views at once: (V - 1, C, D, H, W).
    torch::Tensor warped = WarpFeatures(all_views.slice(0, 1, num_views), hypotheses, geometry.ref_to_src[size_t(s)]);
    const torch::Tensor ref_volume = ref.unsqueeze(2);  // (1, C, 1, H, W), broadcast over views and planes
    StageNet& stage = stages[size_t(s)];
    torch::Tensor cost;
    if (options_.view_aggregation) {
      torch::Tensor squared, weighted;
      if (in_place) {
        // (V_i - V_ref)^2 in one pass over the largest volume, in place.
        squared = torch::mse_loss_out(warped, warped, ref_volume.expand_as(warped), at::Reduction::None);
        observe(".squared", squared);
        const torch::Tensor weight = stage->aggregation(squared).add_(1.0);
        weighted = squared.mul_(weight);
      } else {
        squared = (warped - ref_volume).pow(2);
        observe(".squared", squared);
        weighted = (stage->aggregation(squared) + 1) * squared;
      }
      observe(".weighted", weighted);
      const torch::Tensor sum = weighted.sum(0, /*keepdim=*/true);
      observe(".cost_sum", sum);
      cost = in_place ? sum.div_(double(num_views - 1)) : sum / double(num_views - 1);
    } else {
      const double n = double(num_views);
      const torch::Tensor sum = warped.sum(0, /*keepdim=*/true) + ref_volume;
      const torch::Tensor sum_sq = warped.pow(2).sum(0, /*keepdim=*/true) + ref_volume.pow(2);
      observe(".cost_sum", sum_sq);
      cost = sum_sq / n - (sum / n).pow(2);
    }
    observe(".cost", cost);
    if (channels_last_) cost = cost.contiguous(at::MemoryFormat::ChannelsLast3d);
    const torch::Tensor logits =
        stage->regularization(cost, observer, name + ".regularization.").squeeze(1).to(torch::kFloat32);
    observe(".logits", logits);
    results[size_t(s)] = RegressDepth(logits, hypotheses);
  }
  return results;
}

// ---- Fixed operations -------------------------------------------------------

std::pair<torch::Tensor, torch::Tensor> UniformHypotheses(const torch::Tensor& depth_min,
                                                          const torch::Tensor& depth_max, int planes, int64_t height,
                                                          int64_t width) {
  const torch::Tensor interval = (depth_max - depth_min) / double(planes - 1);
  const torch::Tensor steps = torch::arange(planes, depth_min.options());
  const torch::Tensor depth = depth_min.unsqueeze(1) + interval.unsqueeze(1) * steps.unsqueeze(0);  // (1, D)
  return {depth.unsqueeze(-1).unsqueeze(-1).repeat({1, 1, height, width}), interval};
}

torch::Tensor AdaptiveHypotheses(const torch::Tensor& depth, const torch::Tensor& interval, int planes) {
  const torch::Tensor step = interval.view({-1, 1, 1});
  const torch::Tensor lowest = (depth - step * (planes / 2.0)).clamp_min(0.001);
  const torch::Tensor highest = lowest + step * double(planes);
  const torch::Tensor fraction =
      torch::linspace(0.0, 1.0, planes + 1, depth.options()).slice(0, 0, planes).view({1, -1, 1, 1});
  return lowest.unsqueeze(1) + (highest - lowest).unsqueeze(1) * fraction;
}

torch::Tensor WarpFeatures(const torch::Tensor& src, const torch::Tensor& hypotheses,
                           const torch::Tensor& ref_to_src) {
  const int64_t planes = hypotheses.size(1), height = hypotheses.size(2), width = hypotheses.size(3);
  const auto options = hypotheses.options();
  const torch::Tensor map = ref_to_src.to(options).view({-1, 3, 4});
  const int64_t views = map.size(0);
  const torch::Tensor rot = map.slice(2, 0, 3), trans = map.slice(2, 3, 4);

  const torch::Tensor ys = torch::arange(height, options).view({-1, 1}).expand({height, width}).reshape({-1});
  const torch::Tensor xs = torch::arange(width, options).view({1, -1}).expand({height, width}).reshape({-1});
  const torch::Tensor pixels = torch::stack({xs, ys, torch::ones_like(xs)});  // (3, HW)

  const torch::Tensor rays = torch::matmul(rot, pixels);  // (V, 3, HW)
  const torch::Tensor points =
      rays.unsqueeze(2) * hypotheses.view({1, 1, planes, -1}) + trans.view({views, 3, 1, 1});  // (V, 3, D, HW)
  const torch::Tensor z = points.select(1, 2);
  const torch::Tensor gx = points.select(1, 0) / z / (0.5 * double(width - 1)) - 1;
  const torch::Tensor gy = points.select(1, 1) / z / (0.5 * double(height - 1)) - 1;
  torch::Tensor grid = torch::stack({gx, gy}, -1);  // (V, D, HW, 2)
  // Points behind the camera and non-finite projections go to -2 (more than
  // a pixel outside the image, so every bilinear tap reads the zero padding);
  // clamping to [-2, 2] changes no in-image sample and keeps huge values out
  // of the sampler's integer arithmetic. The features need no mask then.
  grid = grid.masked_fill((z < 0.001).unsqueeze(-1), -2.0);
  grid = torch::nan_to_num(grid, -2.0, 2.0, -2.0).clamp(-2.0, 2.0);
  grid = grid.view({views, planes * height, width, 2}).to(src.scalar_type());

  const torch::Tensor warped = F::grid_sample(src, grid,
                                              F::GridSampleFuncOptions()
                                                  .mode(torch::kBilinear)
                                                  .padding_mode(torch::kZeros)
                                                  .align_corners(true));  // (V, C, D*H, W)
  return warped.view({views, -1, planes, height, width});
}

StageResult RegressDepth(const torch::Tensor& logits, const torch::Tensor& hypotheses) {
  const int64_t planes = logits.size(1);
  const torch::Tensor probability = torch::softmax(logits, 1);
  StageResult r;
  r.depth = torch::sum(probability * hypotheses, {1});
  // Probability of the planes [i - 1, i + 2] (i = expected plane index): a
  // window of 4 over the plane axis, padded 1 before and 2 after.
  const torch::Tensor padded = F::pad(probability.unsqueeze(1), F::PadFuncOptions({0, 0, 0, 0, 1, 2}));
  const torch::Tensor sum4 =
      F::avg_pool3d(padded, F::AvgPool3dFuncOptions({4, 1, 1}).stride({1, 1, 1})).squeeze(1) * 4;
  const torch::Tensor steps = torch::arange(planes, probability.options()).view({1, -1, 1, 1});
  const torch::Tensor index = torch::sum(probability * steps, {1}).to(torch::kLong).clamp(0, planes - 1);
  r.confidence = torch::gather(sum4, 1, index.unsqueeze(1)).squeeze(1);
  return r;
}

void FilterEdges(StageResult* result, double percentage) {
  if (percentage <= 0.0) return;  // keeps every pixel (the threshold is the largest edge)
  torch::Tensor& depth = result->depth;
  const int64_t batch = depth.size(0), height = depth.size(1), width = depth.size(2);
  constexpr int64_t kWindow = 5, kCentre = kWindow * kWindow / 2, kRank = kWindow * (kWindow / 2 + 1);
  const torch::Tensor patches =
      F::unfold(depth.unsqueeze(1), F::UnfoldFuncOptions({kWindow, kWindow}).padding(kWindow / 2));  // (B, 25, HW)
  const torch::Tensor differences = (patches - patches.slice(1, kCentre, kCentre + 1)).abs();
  const torch::Tensor edge = std::get<0>(torch::kthvalue(differences, kRank, 1));  // (B, HW)
  const torch::Tensor sorted = std::get<0>(torch::sort(edge, 1));
  const float cutoff_f = float(height * width) * (100.0f - float(percentage)) / 100.0f;
  const int64_t cutoff = std::clamp<int64_t>(int64_t(cutoff_f), 0, height * width - 1);
  const torch::Tensor threshold = sorted.select(1, cutoff).view({batch, 1, 1});
  const torch::Tensor mask = edge.view({batch, height, width}) > threshold;
  depth = depth.masked_fill(mask, 0.0);
  result->confidence = result->confidence.masked_fill(mask, 0.0);
}

Eigen::Matrix3d StageIntrinsics(const PinholeCamera& camera, int stage) {
  Eigen::Matrix3d K = camera.K();
  const double scale = 1.0 / double(1 << (kNumStages - 1 - stage));
  K.topRows<2>() *= scale;
  return K;
}

torch::Tensor RefToSourceMaps(const Eigen::Matrix3d& K, const std::vector<SE3>& T_world_cam) {
  auto projection = [&K](const SE3& T_world_cam) {
    const SE3 T_cam_world = T_world_cam.inverse();
    Eigen::Matrix4d P = Eigen::Matrix4d::Identity();
    P.topLeftCorner<3, 3>() = K * T_cam_world.rotation();
    P.topRightCorner<3, 1>() = K * T_cam_world.translation();
    return P;
  };
  const Eigen::Matrix4d pixel_to_world = projection(T_world_cam[0]).inverse();
  const int64_t sources = int64_t(T_world_cam.size()) - 1;
  torch::Tensor maps = torch::empty({sources, 3, 4}, torch::kFloat32);
  auto a = maps.accessor<float, 3>();
  for (int64_t v = 0; v < sources; ++v) {
    const Eigen::Matrix4d M = projection(T_world_cam[size_t(v + 1)]) * pixel_to_world;
    for (int r = 0; r < 3; ++r)
      for (int c = 0; c < 4; ++c) a[v][r][c] = float(M(r, c));
  }
  return maps;
}

torch::Tensor ImagesToTensor(const std::vector<const ImageRgb*>& images) {
  const int64_t n = int64_t(images.size());
  const int64_t h = images[0]->height(), w = images[0]->width();
  torch::Tensor t = torch::empty({n, 3, h, w}, torch::kFloat32);
  float* data = t.data_ptr<float>();
  for (int64_t v = 0; v < n; ++v) {
    const Rgb8* px = images[size_t(v)]->data();
    float* r = data + v * 3 * h * w;
    float* g = r + h * w;
    float* b = g + h * w;
    for (int64_t i = 0; i < h * w; ++i) {
      r[i] = float(px[i].r / 255.0);
      g[i] = float(px[i].g / 255.0);
      b[i] = float(px[i].b / 255.0);
    }
  }
  return t;
}

std::vector<int> ViewOrder(const MvsWindow& window) {
  const int ref = window.ResolvedReference();
  std::vector<int> order{ref};
  for (int i = 0; i < int(window.T_world_cam.size()); ++i)
    if (i != ref) order.push_back(i);
  return order;
}

ImageF TensorToImage(const torch::Tensor& t) {
  const torch::Tensor c = t.detach().to(torch::kCPU, torch::kFloat32).contiguous();
  ImageF image(int(c.size(-1)), int(c.size(-2)));
  std::copy(c.data_ptr<float>(), c.data_ptr<float>() + image.size(), image.data());
  return image;
}

torch::Tensor HostPixels(const std::vector<const ImageRgb*>& images, bool pinned) {
  const int64_t n = int64_t(images.size());
  const int64_t h = images[0]->height(), w = images[0]->width();
  torch::Tensor host = torch::empty({n, h, w, 3}, torch::TensorOptions().dtype(torch::kUInt8).pinned_memory(pinned));
  static_assert(sizeof(Rgb8) == 3, "Rgb8 must be 3 packed bytes");
  uint8_t* data = host.data_ptr<uint8_t>();
  for (int64_t v = 0; v < n; ++v) {
    const size_t bytes = size_t(h * w * 3);
    std::memcpy(data + size_t(v) * bytes, images[size_t(v)]->data(), bytes);
  }
  return host;
}

torch::Tensor PixelsToInput(const torch::Tensor& pixels, torch::ScalarType dtype) {
  return pixels.permute({0, 3, 1, 2}).contiguous().to(dtype).div_(255.0);
}

torch::Tensor UploadImages(const std::vector<const ImageRgb*>& images, torch::Device device,
                           torch::ScalarType dtype) {
  const torch::Tensor pixels = HostPixels(images, device.is_cuda()).to(device, /*non_blocking=*/true);
  return PixelsToInput(pixels, dtype);
}

torch::Tensor HostGeometry(const PinholeCamera& camera, const std::vector<SE3>& T_world_cam, double depth_min_m,
                           double depth_max_m, bool pinned) {
  const int64_t per_stage = (int64_t(T_world_cam.size()) - 1) * 12;
  torch::Tensor host =
      torch::empty({kNumStages * per_stage + 2}, torch::TensorOptions().dtype(torch::kFloat32).pinned_memory(pinned));
  for (int s = 0; s < kNumStages; ++s) {
    host.slice(0, s * per_stage, (s + 1) * per_stage)
        .copy_(RefToSourceMaps(StageIntrinsics(camera, s), T_world_cam).view({-1}));
  }
  float* tail = host.data_ptr<float>() + kNumStages * per_stage;
  tail[0] = float(depth_min_m);
  tail[1] = float(depth_max_m);
  return host;
}

WindowGeometry GeometryViews(const torch::Tensor& all, int64_t num_views) {
  const int64_t sources = num_views - 1;
  const int64_t per_stage = sources * 12;
  WindowGeometry g;
  for (int s = 0; s < kNumStages; ++s) {
    g.ref_to_src[size_t(s)] = all.slice(0, s * per_stage, (s + 1) * per_stage).view({sources, 3, 4});
  }
  g.depth_min = all.slice(0, kNumStages * per_stage, kNumStages * per_stage + 1);
  g.depth_max = all.slice(0, kNumStages * per_stage + 1, kNumStages * per_stage + 2);
  return g;
}

WindowGeometry UploadGeometry(const PinholeCamera& camera, const std::vector<SE3>& T_world_cam, double depth_min_m,
                              double depth_max_m, torch::Device device) {
  const torch::Tensor host = HostGeometry(camera, T_world_cam, depth_min_m, depth_max_m, device.is_cuda());
  return GeometryViews(host.to(device, /*non_blocking=*/true), int64_t(T_world_cam.size()));
}

torch::Tensor StackOutput(const StageResult& result) {
  return torch::stack({result.depth.select(0, 0), result.confidence.select(0, 0)}).to(torch::kFloat32);
}

MvsOutput DownloadOutput(const torch::Tensor& stacked) {
  const torch::Tensor both = stacked.to(torch::kCPU);
  return MvsOutput{TensorToImage(both.slice(0, 0, 1)), TensorToImage(both.slice(0, 1, 2))};
}

MvsOutput DownloadOutput(const StageResult& result) { return DownloadOutput(StackOutput(result)); }

StatusOr<torch::Device> ParseDevice(const std::string& device) {
  try {
    torch::Device d(device);
    if (d.is_cuda() && !torch::cuda::is_available()) {
      return FailedPrecondition("device '" + device + "': CUDA is not available in this LibTorch / on this machine");
    }
    if (!d.is_cpu() && !d.is_cuda()) return InvalidArgument("device '" + device + "': only cpu and cuda are supported");
    if (d.is_cuda() && !d.has_index()) d = torch::Device(torch::kCUDA, 0);
    if (d.is_cuda() && d.index() >= int(torch::cuda::device_count())) {
      return InvalidArgument("device '" + device + "': this machine has " + std::to_string(torch::cuda::device_count()) +
                             " CUDA device(s)");
    }
    return d;
  } catch (const std::exception& e) {
    return InvalidArgument("device '" + device + "' is not a device name (cpu, cuda, cuda:N)");
  }
}

}  // namespace tandem::mvs::internal
