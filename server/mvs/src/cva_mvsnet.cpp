#include "tandem/mvs/cva_mvsnet.h"

#include <set>
#include <sstream>

#include "tandem/mvs/internal/device_scope.h"
#include "tandem/mvs/internal/network.h"

namespace tandem::mvs {

using internal::CvaMvsNetModule;

// ---- MvsWeights / MvsFeatures ------------------------------------------------

MvsWeights::MvsWeights() : impl_(std::make_shared<Impl>()) {}
MvsWeights::MvsWeights(std::shared_ptr<const Impl> impl) : impl_(std::move(impl)) {}
MvsWeights::~MvsWeights() = default;
MvsWeights::MvsWeights(const MvsWeights&) = default;
MvsWeights& MvsWeights::operator=(const MvsWeights&) = default;

std::vector<std::string> MvsWeights::names() const {
  std::vector<std::string> out;
  for (const auto& [name, t] : impl_->tensors) out.push_back(name);
  return out;
}
size_t MvsWeights::num_tensors() const { return impl_->tensors.size(); }
size_t MvsWeights::num_values() const {
  size_t n = 0;
  for (const auto& [name, t] : impl_->tensors) n += size_t(t.numel());
  return n;
}

MvsFeatures::MvsFeatures() = default;
MvsFeatures::MvsFeatures(std::shared_ptr<const Impl> impl) : impl_(std::move(impl)) {}
MvsFeatures::~MvsFeatures() = default;
MvsFeatures::MvsFeatures(const MvsFeatures&) = default;
MvsFeatures& MvsFeatures::operator=(const MvsFeatures&) = default;
int MvsFeatures::width() const { return impl_ ? impl_->width : 0; }
int MvsFeatures::height() const { return impl_ ? impl_->height : 0; }

namespace internal {

std::string ShapeString(const torch::Tensor& t) {
  std::ostringstream s;
  for (int64_t i = 0; i < t.dim(); ++i) s << (i ? "x" : "") << t.size(i);
  return t.dim() == 0 ? "scalar" : s.str();
}

Status LoadWeights(CvaMvsNetModule& module, const MvsWeights::Impl& weights) {
  torch::NoGradGuard no_grad;
  std::set<std::string> used;
  auto take = [&](const std::string& name, torch::Tensor& target) -> Status {
    auto it = weights.tensors.find(name);
    if (it == weights.tensors.end()) return NotFound("the weights have no tensor '" + name + "'");
    if (!target.defined() || it->second.sizes() != target.sizes()) {
      return InvalidArgument("weight '" + name + "' has shape " + ShapeString(it->second) + " but the network needs " +
                             (target.defined() ? ShapeString(target) : std::string("none")));
    }
    target.copy_(it->second);
    used.insert(name);
    return Status::Ok();
  };
  for (auto& [name, layer] : module->Layers()) {
    // A layer whose batch norm is absent from the weights but which has a
    // bias there takes them as folded weights.
    if (layer->has_batch_norm() && !weights.tensors.count(name + ".bn.weight") && weights.tensors.count(name + ".bias")) {
      layer->DropBatchNorm();
    }
    TANDEM_RETURN_IF_ERROR(take(name + ".weight", layer->weight()));
    if (layer->bias().defined()) TANDEM_RETURN_IF_ERROR(take(name + ".bias", layer->bias()));
    if (layer->has_batch_norm()) {
      internal::BatchNorm& bn = layer->bn();
      TANDEM_RETURN_IF_ERROR(take(name + ".bn.weight", bn->weight));
      TANDEM_RETURN_IF_ERROR(take(name + ".bn.bias", bn->bias));
      TANDEM_RETURN_IF_ERROR(take(name + ".bn.running_mean", bn->running_mean));
      TANDEM_RETURN_IF_ERROR(take(name + ".bn.running_var", bn->running_var));
    }
  }
  for (const auto& [name, t] : weights.tensors) {
    if (!used.count(name)) {
      return InvalidArgument("weight '" + name + "' (" + ShapeString(t) +
                             ") belongs to no layer of the network for these options");
    }
  }
  return Status::Ok();
}

MvsWeights ModuleWeights(const CvaMvsNetModule& module) {
  auto w = std::make_shared<MvsWeights::Impl>();
  for (const auto& p : module->named_parameters()) {
    w->tensors[p.key()] = p.value().detach().to(torch::kCPU, torch::kFloat32).contiguous().clone();
  }
  for (const auto& b : module->named_buffers()) {
    w->tensors[b.key()] = b.value().detach().to(torch::kCPU, torch::kFloat32).contiguous().clone();
  }
  return MvsWeights(std::move(w));
}

}  // namespace internal

// ---- CvaMvsNet ---------------------------------------------------------------

struct CvaMvsNet::Impl {
  MvsOptions options;
  torch::Device device{torch::kCPU};
  torch::ScalarType dtype = torch::kFloat32;  // of weights, features and cost volumes
  CvaMvsNetModule module{nullptr};
};

CvaMvsNet::CvaMvsNet(std::unique_ptr<Impl> impl) : impl_(std::move(impl)) {}
CvaMvsNet::~CvaMvsNet() = default;
const MvsOptions& CvaMvsNet::options() const { return impl_->options; }

namespace {

StatusOr<std::unique_ptr<CvaMvsNet::Impl>> MakeImpl(const MvsOptions& options, const MvsWeights* weights) {
  TANDEM_RETURN_IF_ERROR(options.Validate());
  TANDEM_ASSIGN_OR_RETURN(torch::Device device, internal::ParseDevice(options.device));
  try {
    auto impl = std::make_unique<CvaMvsNet::Impl>();
    impl->options = options;
    impl->device = device;
    impl->module = CvaMvsNetModule(options);
    if (weights) {
      TANDEM_RETURN_IF_ERROR(internal::LoadWeights(impl->module, weights->impl()));
      // Inference: batch norm with running statistics is an affine map.
      impl->module->FoldBatchNorm();
    }
    impl->module->eval();
    impl->module->to(device);
    if (options.precision == MvsPrecision::kFloat16) {
      impl->dtype = torch::kHalf;
      impl->module->to(torch::kHalf);
    }
    if (device.is_cuda() && options.channels_last) impl->module->ToChannelsLast();
    if (device.is_cuda() && options.cudnn_benchmark) at::globalContext().setBenchmarkCuDNN(true);
    return impl;
  } catch (const std::exception& e) {
    return Internal(std::string("building CVA-MVSNet failed: ") + e.what());
  }
}

}  // namespace

StatusOr<std::unique_ptr<CvaMvsNet>> CvaMvsNet::Create(const MvsOptions& options) {
  TANDEM_ASSIGN_OR_RETURN(auto impl, MakeImpl(options, nullptr));
  return std::unique_ptr<CvaMvsNet>(new CvaMvsNet(std::move(impl)));
}

StatusOr<std::unique_ptr<CvaMvsNet>> CvaMvsNet::Create(const MvsOptions& options, const MvsWeights& weights) {
  TANDEM_ASSIGN_OR_RETURN(auto impl, MakeImpl(options, &weights));
  return std::unique_ptr<CvaMvsNet>(new CvaMvsNet(std::move(impl)));
}

MvsWeights CvaMvsNet::weights() const { return internal::ModuleWeights(impl_->module); }

StatusOr<MvsFeatures> CvaMvsNet::ComputeFeatures(const ImageRgb& image, CudaStream stream) {
  if (image.empty() || image.width() % kImageSizeMultiple != 0 || image.height() % kImageSizeMultiple != 0) {
    return InvalidArgument("image size " + std::to_string(image.width()) + "x" + std::to_string(image.height()) +
                           " is not a positive multiple of " + std::to_string(kImageSizeMultiple));
  }
  try {
    internal::StreamScope scope(impl_->device, stream);
    c10::InferenceMode inference;  // no autograd bookkeeping per operation
    const torch::Tensor x = internal::UploadImages({&image}, impl_->device, impl_->dtype);
    auto f = std::make_shared<MvsFeatures::Impl>();
    f->stages = impl_->module->feature(x);
    f->width = image.width();
    f->height = image.height();
    return MvsFeatures(std::move(f));
  } catch (const std::exception& e) {
    return Internal(std::string("CVA-MVSNet features failed: ") + e.what());
  }
}

StatusOr<MvsOutput> CvaMvsNet::PredictFromFeatures(const MvsWindow& window, const std::vector<MvsFeatures>& features,
                                                   CudaStream stream) {
  TANDEM_RETURN_IF_ERROR(ValidateWindow(window, impl_->options));
  if (features.size() != window.T_world_cam.size()) {
    return InvalidArgument("got " + std::to_string(features.size()) + " feature sets for a window of " +
                           std::to_string(window.T_world_cam.size()) + " views");
  }
  for (size_t i = 0; i < features.size(); ++i) {
    if (features[i].empty() || features[i].width() != window.camera.width ||
        features[i].height() != window.camera.height) {
      return InvalidArgument("features " + std::to_string(i) + " are empty or of another image size than the camera");
    }
    const torch::Tensor& f = features[i].impl().stages[0];
    if (f.device() != impl_->device || f.scalar_type() != impl_->dtype) {
      return InvalidArgument("features " + std::to_string(i) + " were computed by a network of another device or precision");
    }
  }
  try {
    internal::StreamScope scope(impl_->device, stream);
    c10::InferenceMode inference;  // no autograd bookkeeping per operation
    const std::vector<int> order = internal::ViewOrder(window);
    std::vector<std::array<torch::Tensor, kNumStages>> ordered;
    std::vector<SE3> poses;
    for (int v : order) {
      ordered.push_back(features[size_t(v)].impl().stages);
      poses.push_back(window.T_world_cam[size_t(v)]);
    }
    const internal::WindowGeometry geometry =
        internal::UploadGeometry(window.camera, poses, window.depth_min_m, window.depth_max_m, impl_->device);
    auto results = impl_->module->PredictDepth(ordered, geometry);
    internal::StageResult& last = results[kNumStages - 1];
    internal::FilterEdges(&last, impl_->options.discard_percentage);
    return internal::DownloadOutput(last);
  } catch (const std::exception& e) {
    return Internal(std::string("CVA-MVSNet failed: ") + e.what());
  }
}

StatusOr<MvsOutput> CvaMvsNet::Predict(const MvsWindow& window, CudaStream stream) {
  TANDEM_RETURN_IF_ERROR(ValidateWindow(window, impl_->options));
  if (window.images.size() != window.T_world_cam.size()) {
    return InvalidArgument("the window has " + std::to_string(window.images.size()) + " images and " +
                           std::to_string(window.T_world_cam.size()) + " poses");
  }
  std::vector<MvsFeatures> features;
  try {
    internal::StreamScope scope(impl_->device, stream);
    c10::InferenceMode inference;  // no autograd bookkeeping per operation
    // One batched pass of the feature network over all views.
    std::vector<const ImageRgb*> images;
    for (const ImageRgb& image : window.images) images.push_back(&image);
    const torch::Tensor x = internal::UploadImages(images, impl_->device, impl_->dtype);
    const auto stages = impl_->module->feature(x);
    for (int64_t v = 0; v < int64_t(images.size()); ++v) {
      auto f = std::make_shared<MvsFeatures::Impl>();
      for (int s = 0; s < kNumStages; ++s) f->stages[size_t(s)] = stages[size_t(s)].slice(0, v, v + 1);
      f->width = window.camera.width;
      f->height = window.camera.height;
      features.emplace_back(std::move(f));
    }
  } catch (const std::exception& e) {
    return Internal(std::string("CVA-MVSNet features failed: ") + e.what());
  }
  return PredictFromFeatures(window, features, stream);
}

}  // namespace tandem::mvs
