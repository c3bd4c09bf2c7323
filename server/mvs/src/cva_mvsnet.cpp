#include "tandem/mvs/cva_mvsnet.h"

#include <map>
#include <set>
#include <sstream>
#include <tuple>

#ifdef TANDEM_TORCH_CUDA
#include <ATen/cuda/CUDAEvent.h>
#endif

#include "tandem/mvs/internal/cuda_graph.h"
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

namespace {

// What a captured graph computes; with the image size and view count it
// keys the graphs of a network.
enum class GraphKind { kFeatures, kWindowFromFeatures, kWindowFromImages };
using GraphKey = std::tuple<GraphKind, int, int, int>;
// More shapes than this in one process are unusual; past it the graphs (and
// their memory pools) are dropped and captured again as needed.
constexpr size_t kMaxGraphs = 8;

// Static inputs and the graph of one key.
struct GraphSlot {
  std::unique_ptr<internal::CapturedGraph> graph = std::make_unique<internal::CapturedGraph>();
  torch::Tensor pixels;                         // (V, H, W, 3) uint8
  std::array<torch::Tensor, kNumStages> views;  // (V, C_s, H_s, W_s), reference first
  torch::Tensor geometry;                       // packed (HostGeometry)
};

}  // namespace

struct CvaMvsNet::Impl {
  MvsOptions options;
  torch::Device device{torch::kCPU};
  torch::ScalarType dtype = torch::kFloat32;  // of weights, features and cost volumes
  CvaMvsNetModule module{nullptr};
  MvsWeights weights;  // as given (or initialised), float32, before any FP16 scaling
  bool use_graphs = false;
  std::string graph_failure;  // why graphs were turned off after a failed capture
  std::map<GraphKey, GraphSlot> graphs;

  GraphSlot& Slot(GraphKind kind, int width, int height, int views) {
    const GraphKey key{kind, width, height, views};
    if (graphs.size() >= kMaxGraphs && !graphs.count(key)) graphs.clear();
    return graphs[key];
  }

  // Stage-3 depth and confidence as one (2, H, W) float tensor.
  std::vector<torch::Tensor> WindowOutput(const std::array<torch::Tensor, kNumStages>& views,
                                          const internal::WindowGeometry& geometry) {
    auto results = module->PredictDepth(views, geometry);
    internal::StageResult& last = results[kNumStages - 1];
    internal::FilterEdges(&last, options.discard_percentage);
    return {internal::StackOutput(last)};
  }

  // Runs `body` through the slot's graph; if capturing fails, graphs are
  // turned off for this network and the body runs eagerly.
  std::vector<torch::Tensor> RunGraph(GraphSlot& slot, const internal::CapturedGraph::Body& body) {
    try {
      return slot.graph->Run(body, device);
    } catch (const std::exception& e) {
      if (slot.graph->captured()) throw;  // a failed replay is a real error
      // The slots stay until the next call (the caller still uses this one).
      use_graphs = false;
      graph_failure = e.what();
      return body();
    }
  }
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
    impl->weights = internal::ModuleWeights(impl->module);
    if (options.precision == MvsPrecision::kFloat16) {
      // Keeps the cost volumes within half precision's range (65504).
      impl->module->ScaleStageFeatures(internal::kHalfPrecisionFeatureScale);
    }
    impl->module->to(device);
    if (options.precision == MvsPrecision::kFloat16) {
      impl->dtype = torch::kHalf;
      impl->module->to(torch::kHalf);
    }
    if (device.is_cuda() && options.channels_last) impl->module->ToChannelsLast();
    if (device.is_cuda() && options.channels_last_features) impl->module->FeaturesToChannelsLast();
    if (device.is_cuda() && options.cudnn_benchmark) at::globalContext().setBenchmarkCuDNN(true);
    if (device.is_cuda() && options.fused_conv_relu) impl->module->UseFusedConvRelu(true);
    impl->use_graphs = device.is_cuda() && options.cuda_graphs && internal::CapturedGraph::Available();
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

MvsWeights CvaMvsNet::weights() const { return impl_->weights; }

std::string CvaMvsNet::CudaGraphState() const {
  if (!impl_->graph_failure.empty()) return "off (capture failed: " + impl_->graph_failure + ")";
  if (impl_->use_graphs) return "on";
  if (!impl_->device.is_cuda()) return "off (CPU)";
  if (!impl_->options.cuda_graphs) return "off (options)";
  return "off (this LibTorch build has no CUDA graphs)";
}

StatusOr<MvsFeatures> CvaMvsNet::ComputeFeatures(const ImageRgb& image, CudaStream stream) {
  if (image.empty() || image.width() % kImageSizeMultiple != 0 || image.height() % kImageSizeMultiple != 0) {
    return InvalidArgument("image size " + std::to_string(image.width()) + "x" + std::to_string(image.height()) +
                           " is not a positive multiple of " + std::to_string(kImageSizeMultiple));
  }
  try {
    internal::StreamScope scope(impl_->device, stream);
    c10::InferenceMode inference;  // no autograd bookkeeping per operation
    if (!impl_->use_graphs && !impl_->graphs.empty()) impl_->graphs.clear();  // after a failed capture
    auto f = std::make_shared<MvsFeatures::Impl>();
    f->width = image.width();
    f->height = image.height();
    if (impl_->use_graphs) {
      GraphSlot& slot = impl_->Slot(GraphKind::kFeatures, image.width(), image.height(), 1);
      if (!slot.pixels.defined()) {
        slot.pixels = torch::empty({1, image.height(), image.width(), 3},
                                   torch::TensorOptions().dtype(torch::kUInt8).device(impl_->device));
      }
      slot.graph->Acquire();
      slot.pixels.copy_(internal::HostPixels({&image}, /*pinned=*/true), /*non_blocking=*/true);
      const auto out = impl_->RunGraph(slot, [this, &slot] {
        const auto stages = impl_->module->feature(internal::PixelsToInput(slot.pixels, impl_->dtype));
        return std::vector<torch::Tensor>(stages.begin(), stages.end());
      });
      // The graph's outputs are overwritten by its next replay: the cache
      // gets its own copies.
      for (int s = 0; s < kNumStages; ++s) f->stages[size_t(s)] = out[size_t(s)].clone();
      slot.graph->Release();
      return MvsFeatures(std::move(f));
    }
    const torch::Tensor x = internal::UploadImages({&image}, impl_->device, impl_->dtype);
    f->stages = impl_->module->feature(x);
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
    if (!impl_->use_graphs && !impl_->graphs.empty()) impl_->graphs.clear();  // after a failed capture
    const std::vector<int> order = internal::ViewOrder(window);
    const int64_t num_views = int64_t(order.size());
    std::array<std::vector<torch::Tensor>, kNumStages> per_stage;
    std::vector<SE3> poses;
    for (int v : order) {
      for (int s = 0; s < kNumStages; ++s) per_stage[size_t(s)].push_back(features[size_t(v)].impl().stages[size_t(s)]);
      poses.push_back(window.T_world_cam[size_t(v)]);
    }
    const bool cuda = impl_->device.is_cuda();
    const torch::Tensor host_geometry =
        internal::HostGeometry(window.camera, poses, window.depth_min_m, window.depth_max_m, /*pinned=*/cuda);
    if (impl_->use_graphs) {
      GraphSlot& slot =
          impl_->Slot(GraphKind::kWindowFromFeatures, window.camera.width, window.camera.height, int(num_views));
      if (!slot.geometry.defined()) {
        for (int s = 0; s < kNumStages; ++s) {
          const torch::Tensor& f = per_stage[size_t(s)][0];
          slot.views[size_t(s)] = torch::empty({num_views, f.size(1), f.size(2), f.size(3)}, f.options());
        }
        slot.geometry = torch::empty(host_geometry.sizes(), torch::TensorOptions().dtype(torch::kFloat32).device(impl_->device));
      }
      slot.graph->Acquire();
      // The cached features go into the graph's input (the batch the eager
      // path would concatenate anyway).
      for (int s = 0; s < kNumStages; ++s) torch::cat_out(slot.views[size_t(s)], per_stage[size_t(s)], 0);
      slot.geometry.copy_(host_geometry, /*non_blocking=*/true);
      const auto out = impl_->RunGraph(slot, [this, &slot, num_views] {
        return impl_->WindowOutput(slot.views, internal::GeometryViews(slot.geometry, num_views));
      });
      MvsOutput result = internal::DownloadOutput(out[0]);
      slot.graph->Release();
      return result;
    }
    std::array<torch::Tensor, kNumStages> views;
    for (int s = 0; s < kNumStages; ++s) views[size_t(s)] = torch::cat(per_stage[size_t(s)], 0);
    const internal::WindowGeometry geometry =
        internal::GeometryViews(host_geometry.to(impl_->device, /*non_blocking=*/true), num_views);
    return internal::DownloadOutput(impl_->WindowOutput(views, geometry)[0]);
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
  try {
    internal::StreamScope scope(impl_->device, stream);
    c10::InferenceMode inference;  // no autograd bookkeeping per operation
    if (!impl_->use_graphs && !impl_->graphs.empty()) impl_->graphs.clear();  // after a failed capture
    // One batched pass of the feature network over all views, reference
    // first: its outputs are the cost step's input batch as they are.
    const std::vector<int> order = internal::ViewOrder(window);
    const int64_t num_views = int64_t(order.size());
    std::vector<const ImageRgb*> images;
    std::vector<SE3> poses;
    for (int v : order) {
      images.push_back(&window.images[size_t(v)]);
      poses.push_back(window.T_world_cam[size_t(v)]);
    }
    const bool cuda = impl_->device.is_cuda();
    const torch::Tensor host_pixels = internal::HostPixels(images, /*pinned=*/cuda);
    const torch::Tensor host_geometry =
        internal::HostGeometry(window.camera, poses, window.depth_min_m, window.depth_max_m, /*pinned=*/cuda);
    if (impl_->use_graphs) {
      GraphSlot& slot =
          impl_->Slot(GraphKind::kWindowFromImages, window.camera.width, window.camera.height, int(num_views));
      if (!slot.pixels.defined()) {
        slot.pixels = torch::empty(host_pixels.sizes(), torch::TensorOptions().dtype(torch::kUInt8).device(impl_->device));
        slot.geometry = torch::empty(host_geometry.sizes(), torch::TensorOptions().dtype(torch::kFloat32).device(impl_->device));
      }
      slot.graph->Acquire();
      slot.pixels.copy_(host_pixels, /*non_blocking=*/true);
      slot.geometry.copy_(host_geometry, /*non_blocking=*/true);
      const auto out = impl_->RunGraph(slot, [this, &slot, num_views] {
        return impl_->WindowOutput(impl_->module->feature(internal::PixelsToInput(slot.pixels, impl_->dtype)),
                                   internal::GeometryViews(slot.geometry, num_views));
      });
      MvsOutput result = internal::DownloadOutput(out[0]);
      slot.graph->Release();
      return result;
    }
    const torch::Tensor x = internal::PixelsToInput(host_pixels.to(impl_->device, /*non_blocking=*/true), impl_->dtype);
    const internal::WindowGeometry geometry =
        internal::GeometryViews(host_geometry.to(impl_->device, /*non_blocking=*/true), num_views);
    return internal::DownloadOutput(impl_->WindowOutput(impl_->module->feature(x), geometry)[0]);
  } catch (const std::exception& e) {
    return Internal(std::string("CVA-MVSNet failed: ") + e.what());
  }
}

StatusOr<std::vector<std::pair<std::string, double>>> CvaMvsNet::ProfileWindow(const MvsWindow& window,
                                                                                  CudaStream stream) {
  if (!impl_->device.is_cuda()) return FailedPrecondition("ProfileWindow needs a CUDA network");
  TANDEM_RETURN_IF_ERROR(ValidateWindow(window, impl_->options));
  if (window.images.size() != window.T_world_cam.size()) {
    return InvalidArgument("the window has " + std::to_string(window.images.size()) + " images and " +
                           std::to_string(window.T_world_cam.size()) + " poses");
  }
#ifdef TANDEM_TORCH_CUDA
  try {
    internal::StreamScope scope(impl_->device, stream);
    c10::InferenceMode inference;
    std::vector<std::pair<std::string, std::unique_ptr<at::cuda::CUDAEvent>>> marks;
    auto mark = [&marks](const std::string& name) {
      marks.emplace_back(name, std::make_unique<at::cuda::CUDAEvent>(cudaEventDefault));  // with timing
      marks.back().second->record();
    };
    const internal::TensorObserver observer = [&mark](const std::string& name, const torch::Tensor&) { mark(name); };
    const std::vector<int> order = internal::ViewOrder(window);
    std::vector<const ImageRgb*> images;
    std::vector<SE3> poses;
    for (int v : order) {
      images.push_back(&window.images[size_t(v)]);
      poses.push_back(window.T_world_cam[size_t(v)]);
    }
    mark("start");
    const torch::Tensor x = internal::UploadImages(images, impl_->device, impl_->dtype);
    const internal::WindowGeometry geometry =
        internal::UploadGeometry(window.camera, poses, window.depth_min_m, window.depth_max_m, impl_->device);
    mark("upload");
    const auto views = impl_->module->feature(x, &observer);
    auto results = impl_->module->PredictDepth(views, geometry, &observer);
    internal::FilterEdges(&results[kNumStages - 1], impl_->options.discard_percentage);
    (void)internal::DownloadOutput(results[kNumStages - 1]);
    mark("download");
    marks.back().second->synchronize();
    std::vector<std::pair<std::string, double>> out;
    for (size_t i = 1; i < marks.size(); ++i) {
      out.emplace_back(marks[i].first, double(marks[i - 1].second->elapsed_time(*marks[i].second)));
    }
    return out;
  } catch (const std::exception& e) {
    return Internal(std::string("profiling CVA-MVSNet failed: ") + e.what());
  }
#else
  (void)stream;
  return FailedPrecondition("this build has no CUDA code");
#endif
}

}  // namespace tandem::mvs
