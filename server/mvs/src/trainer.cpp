#include "tandem/mvs/trainer.h"

#include <chrono>
#include <condition_variable>
#include <cstdio>
#include <deque>
#include <filesystem>
#include <map>
#include <mutex>
#include <optional>
#include <thread>

#include <torch/version.h>

#include "tandem/eval/depth_metrics.h"
#include "tandem/mvs/internal/device_scope.h"
#include "tandem/mvs/internal/network.h"
#include "tandem/mvs/internal/tensor_file.h"

namespace tandem::mvs {
namespace {

using Clock = std::chrono::steady_clock;
constexpr int kCheckpointVersion = 1;

double Seconds(Clock::time_point since) { return std::chrono::duration<double>(Clock::now() - since).count(); }

std::string Number(double v) {
  char buf[32];
  std::snprintf(buf, sizeof(buf), "%.17g", v);
  return buf;
}

// Every option that decides the course of a run, as checkpoint metadata.
std::map<std::string, std::string> RunMetadata(const TrainingOptions& o) {
  std::map<std::string, std::string> m = internal::ArchitectureMetadata(o.model);
  const TrainingDataOptions& d = o.data;
  m["data.width"] = std::to_string(d.width);
  m["data.height"] = std::to_string(d.height);
  m["data.windows_per_scene"] = std::to_string(d.windows_per_scene);
  m["data.trajectory_frames"] = std::to_string(d.trajectory_frames);
  m["data.min_baseline_m"] = Number(d.min_baseline_m);
  m["data.max_baseline_m"] = Number(d.max_baseline_m);
  m["data.max_keyframe_rotation_deg"] = Number(d.max_keyframe_rotation_deg);
  m["data.photometric_probability"] = Number(d.photometric_probability);
  m["data.depth_max_factor_min"] = Number(d.depth_max_factor_min);
  m["data.depth_max_factor_max"] = Number(d.depth_max_factor_max);
  m["data_seed"] = std::to_string(o.data_seed);
  m["validation_seed"] = std::to_string(o.validation_seed);
  m["init_seed"] = std::to_string(o.init_seed);
  m["planned_steps"] = std::to_string(o.planned_steps);
  m["learning_rate"] = Number(o.learning_rate);
  m["final_learning_rate_fraction"] = Number(o.final_learning_rate_fraction);
  m["adam_beta1"] = Number(o.adam_beta1);
  m["adam_beta2"] = Number(o.adam_beta2);
  m["adam_epsilon"] = Number(o.adam_epsilon);
  m["batch_norm_momentum"] = Number(o.batch_norm_momentum);
  m["repeat_windows"] = std::to_string(o.repeat_windows);
  return m;
}

// Renders the windows of steps first, first + 1, ... ahead on one thread.
class Prefetcher {
 public:
  Prefetcher(const TrainingWindowSource& source, uint64_t first, size_t capacity)
      : source_(source), next_(first), capacity_(capacity), thread_([this] { Run(); }) {}
  ~Prefetcher() {
    {
      std::lock_guard<std::mutex> lock(mutex_);
      stop_ = true;
    }
    changed_.notify_all();
    thread_.join();
  }
  StatusOr<TrainingWindow> Next() {
    std::unique_lock<std::mutex> lock(mutex_);
    changed_.wait(lock, [this] { return !queue_.empty(); });
    StatusOr<TrainingWindow> w = std::move(queue_.front());
    queue_.pop_front();
    changed_.notify_all();
    return w;
  }

 private:
  void Run() {
    while (true) {
      uint64_t index;
      {
        std::unique_lock<std::mutex> lock(mutex_);
        changed_.wait(lock, [this] { return stop_ || queue_.size() < capacity_; });
        if (stop_) return;
        index = next_++;
      }
      StatusOr<TrainingWindow> w = source_.Window(index);
      std::lock_guard<std::mutex> lock(mutex_);
      queue_.push_back(std::move(w));
      changed_.notify_all();
    }
  }

  const TrainingWindowSource& source_;
  std::mutex mutex_;
  std::condition_variable changed_;
  std::deque<StatusOr<TrainingWindow>> queue_;
  uint64_t next_;
  size_t capacity_;
  bool stop_ = false;
  std::thread thread_;  // last: starts once the rest is built
};

struct Forward {
  torch::Tensor loss;
  std::array<torch::Tensor, kNumStages> stage_loss;
  torch::Tensor depth;  // stage 3, (1, H, W)
};

}  // namespace

Status TrainingOptions::Validate() const {
  TANDEM_RETURN_IF_ERROR(model.Validate());
  TANDEM_RETURN_IF_ERROR(data.Validate());
  if (model.precision != MvsPrecision::kFloat32) return InvalidArgument("model.precision: training runs in fp32");
  if (model.num_views != data.num_views) {
    return InvalidArgument("model.num_views = " + std::to_string(model.num_views) + " but data.num_views = " +
                           std::to_string(data.num_views));
  }
  if (planned_steps < 1) return InvalidArgument("planned_steps must be >= 1");
  if (!(learning_rate > 0.0)) return InvalidArgument("learning_rate must be positive");
  if (!(final_learning_rate_fraction > 0.0 && final_learning_rate_fraction <= 1.0)) {
    return InvalidArgument("final_learning_rate_fraction must be in (0, 1]");
  }
  if (!(adam_beta1 >= 0.0 && adam_beta1 < 1.0) || !(adam_beta2 >= 0.0 && adam_beta2 < 1.0)) {
    return InvalidArgument("adam_beta1/adam_beta2 must be in [0, 1)");
  }
  if (!(adam_epsilon > 0.0)) return InvalidArgument("adam_epsilon must be positive");
  if (!(batch_norm_momentum > 0.0 && batch_norm_momentum <= 1.0)) {
    return InvalidArgument("batch_norm_momentum must be in (0, 1]");
  }
  if (repeat_windows < 0) return InvalidArgument("repeat_windows must be >= 0");
  if (validation_windows < 0) return InvalidArgument("validation_windows must be >= 0");
  if (prefetch_windows < 0) return InvalidArgument("prefetch_windows must be >= 0");
  return Status::Ok();
}

struct Trainer::Impl {
  TrainingOptions options;
  std::string dir;
  torch::Device device{torch::kCPU};
  internal::CvaMvsNetModule module{nullptr};
  std::vector<std::string> names;  // of the parameters, in module order
  std::vector<torch::Tensor> params, adam_m, adam_v;
  int step = 0;
  bool resumed = false;
  std::unique_ptr<TrainingWindowSource> source, validation_source;
  std::unique_ptr<Prefetcher> prefetcher;
  std::map<uint64_t, TrainingWindow> repeated;  // repeat_windows > 0
  std::vector<TrainingWindow> validation;

  std::string CheckpointPath() const { return dir + "/" + kCheckpointFileName; }

  StatusOr<TrainingWindow> NextWindow() {
    if (options.repeat_windows > 0) {
      const uint64_t index = uint64_t(step % options.repeat_windows);
      auto it = repeated.find(index);
      if (it == repeated.end()) {
        TANDEM_ASSIGN_OR_RETURN(TrainingWindow w, source->Window(index));
        it = repeated.emplace(index, std::move(w)).first;
      }
      return it->second;
    }
    if (options.prefetch_windows == 0) return source->Window(uint64_t(step));
    if (!prefetcher) prefetcher = std::make_unique<Prefetcher>(*source, uint64_t(step), size_t(options.prefetch_windows));
    return prefetcher->Next();
  }

  Forward Run(const TrainingWindow& tw) {
    const MvsWindow& w = tw.window;
    const std::vector<int> order = internal::ViewOrder(w);
    std::vector<const ImageRgb*> images;
    std::vector<SE3> poses;
    for (int v : order) {
      images.push_back(&w.images[size_t(v)]);
      poses.push_back(w.T_world_cam[size_t(v)]);
    }
    const torch::Tensor x = internal::UploadImages(images, device, torch::kFloat32);
    const std::array<torch::Tensor, kNumStages> stages = module->feature(x);
    std::vector<std::array<torch::Tensor, kNumStages>> features(order.size());
    for (size_t v = 0; v < order.size(); ++v)
      for (int s = 0; s < kNumStages; ++s) features[v][size_t(s)] = stages[size_t(s)].slice(0, int64_t(v), int64_t(v) + 1);
    const internal::WindowGeometry geometry =
        internal::UploadGeometry(w.camera, poses, w.depth_min_m, w.depth_max_m, device);
    const auto results = module->PredictDepth(features, geometry);

    const torch::Tensor gt =
        torch::from_blob(const_cast<float*>(tw.depth.data()), {tw.depth.height(), tw.depth.width()}, torch::kFloat32)
            .to(device);
    Forward f;
    for (int s = 0; s < kNumStages; ++s) {
      const int64_t stride = int64_t(1) << (kNumStages - 1 - s);
      const torch::Tensor gt_s = gt.slice(0, 0, gt.size(0), stride).slice(1, 0, gt.size(1), stride).unsqueeze(0);
      const torch::Tensor mask = (gt_s > w.depth_min_m).to(torch::kFloat32);
      const torch::Tensor l = ((results[size_t(s)].depth - gt_s).abs() * mask).sum() / mask.sum().clamp_min(1.0);
      f.stage_loss[size_t(s)] = l;
      f.loss = f.loss.defined() ? f.loss + l : l;
    }
    f.depth = results[kNumStages - 1].depth;
    return f;
  }

  void Update(double lr) {
    torch::NoGradGuard no_grad;
    const double b1 = options.adam_beta1, b2 = options.adam_beta2;
    const double t = double(step + 1);
    const double correction1 = 1.0 - std::pow(b1, t), correction2 = 1.0 - std::pow(b2, t);
    for (size_t i = 0; i < params.size(); ++i) {
      const torch::Tensor& g = params[i].grad();
      if (!g.defined()) continue;
      adam_m[i].mul_(b1).add_(g, 1.0 - b1);
      adam_v[i].mul_(b2).addcmul_(g, g, 1.0 - b2);
      const torch::Tensor denom = (adam_v[i].sqrt() / std::sqrt(correction2)).add_(options.adam_epsilon);
      params[i].addcdiv_(adam_m[i], denom, -lr / correction1);
    }
  }

  Status Load(const std::string& path) {
    TANDEM_ASSIGN_OR_RETURN(internal::TensorFile file, internal::ReadTensorFile(path));
    auto meta = [&file](const std::string& key) {
      auto it = file.metadata.find(key);
      return it == file.metadata.end() ? std::string("(absent)") : it->second;
    };
    if (meta("format") != kCheckpointFormat) {
      return DataLoss(path + ": metadata format \"" + meta("format") + "\" is not \"" + kCheckpointFormat + "\"");
    }
    if (meta("format_version") != std::to_string(kCheckpointVersion)) {
      return DataLoss(path + ": checkpoint format_version " + meta("format_version") + " is not " +
                      std::to_string(kCheckpointVersion));
    }
    for (const auto& [key, value] : RunMetadata(options)) {
      if (meta(key) != value) {
        return InvalidArgument(path + ": " + key + " is " + meta(key) + " in the checkpoint but " + value +
                               " now (resume with the same settings, or use another folder for a new run)");
      }
    }
    torch::NoGradGuard no_grad;
    auto take = [&](const std::string& name, torch::Tensor& target) -> Status {
      auto it = file.tensors.find(name);
      if (it == file.tensors.end()) return DataLoss(path + ": no tensor '" + name + "'");
      if (it->second.sizes() != target.sizes() || it->second.scalar_type() != torch::kFloat32) {
        return DataLoss(path + ": tensor '" + name + "' is " + internal::ShapeString(it->second) + " " +
                        c10::toString(it->second.scalar_type()) + ", the network needs " +
                        internal::ShapeString(target) + " Float");
      }
      target.copy_(it->second);
      return Status::Ok();
    };
    for (size_t i = 0; i < params.size(); ++i) {
      TANDEM_RETURN_IF_ERROR(take("model/" + names[i], params[i]));
      TANDEM_RETURN_IF_ERROR(take("adam.m/" + names[i], adam_m[i]));
      TANDEM_RETURN_IF_ERROR(take("adam.v/" + names[i], adam_v[i]));
    }
    for (auto& b : module->named_buffers()) TANDEM_RETURN_IF_ERROR(take("model/" + b.key(), b.value()));
    const std::string s = meta("step");
    char* end = nullptr;
    const long v = std::strtol(s.c_str(), &end, 10);
    if (s.empty() || *end != '\0' || v < 0) return DataLoss(path + ": metadata step \"" + s + "\"");
    step = int(v);
    return Status::Ok();
  }
};

Trainer::Trainer(std::unique_ptr<Impl> impl) : impl_(std::move(impl)) {}
Trainer::~Trainer() = default;
int Trainer::step() const { return impl_->step; }
bool Trainer::resumed() const { return impl_->resumed; }

double Trainer::LearningRate(int step) const {
  const TrainingOptions& o = impl_->options;
  const double progress = std::min(1.0, double(step) / double(o.planned_steps));
  return o.learning_rate * (1.0 - (1.0 - o.final_learning_rate_fraction) * progress);
}

StatusOr<std::unique_ptr<Trainer>> Trainer::Create(const TrainingOptions& options, const std::string& checkpoint_dir) {
  TANDEM_RETURN_IF_ERROR(options.Validate());
  TANDEM_ASSIGN_OR_RETURN(torch::Device device, internal::ParseDevice(options.model.device));
  std::error_code ec;
  std::filesystem::create_directories(checkpoint_dir, ec);
  if (ec) return NotFound(checkpoint_dir + ": cannot create the checkpoint folder: " + ec.message());
  auto impl = std::make_unique<Impl>();
  impl->options = options;
  impl->dir = checkpoint_dir;
  impl->device = device;
  try {
    internal::StreamScope scope(device, nullptr);
    torch::manual_seed(options.init_seed);
    MvsOptions cpu = options.model;
    cpu.device = "cpu";
    impl->module = internal::CvaMvsNetModule(cpu);
    for (auto& [name, layer] : impl->module->Layers()) {
      if (layer->has_batch_norm()) layer->bn()->momentum = options.batch_norm_momentum;
    }
    impl->module->to(device);
    impl->module->train();
    for (const auto& p : impl->module->named_parameters()) {
      impl->names.push_back(p.key());
      impl->params.push_back(p.value());
      impl->adam_m.push_back(torch::zeros_like(p.value()));
      impl->adam_v.push_back(torch::zeros_like(p.value()));
    }
    if (std::filesystem::exists(impl->CheckpointPath())) {
      TANDEM_RETURN_IF_ERROR(impl->Load(impl->CheckpointPath()));
      impl->resumed = true;
    }
  } catch (const std::exception& e) {
    return Internal(std::string("setting up training failed: ") + e.what());
  }
  impl->source = std::make_unique<TrainingWindowSource>(options.data, options.data_seed);
  impl->validation_source = std::make_unique<TrainingWindowSource>(options.data, options.validation_seed);
  return std::unique_ptr<Trainer>(new Trainer(std::move(impl)));
}

StatusOr<StepReport> Trainer::Step() {
  Impl& m = *impl_;
  StepReport r;
  const auto t0 = Clock::now();
  TANDEM_ASSIGN_OR_RETURN(TrainingWindow window, m.NextWindow());
  r.data_wait_s = Seconds(t0);
  const auto t1 = Clock::now();
  try {
    internal::StreamScope scope(m.device, nullptr);
    m.module->train();
    for (torch::Tensor& p : m.params) {
      if (p.grad().defined()) p.grad().zero_();
    }
    Forward f = m.Run(window);
    f.loss.backward();
    r.loss = f.loss.item<double>();
    if (!std::isfinite(r.loss)) {
      return Internal("the loss is not finite at step " + std::to_string(m.step) + " (window " +
                      std::to_string(m.step) + ", room seed " + std::to_string(window.scene_seed) + ")");
    }
    for (int s = 0; s < kNumStages; ++s) r.stage_loss[size_t(s)] = f.stage_loss[size_t(s)].item<double>();
    r.learning_rate = LearningRate(m.step);
    m.Update(r.learning_rate);
  } catch (const std::exception& e) {
    return Internal("training step " + std::to_string(m.step) + " failed: " + e.what());
  }
  ++m.step;
  r.step = m.step;
  r.step_s = Seconds(t1);
  return r;
}

StatusOr<ValidationReport> Trainer::Validate() {
  Impl& m = *impl_;
  const int n = m.options.validation_windows;
  while (int(m.validation.size()) < n) {
    // One window per room: index i * windows_per_scene starts room i.
    const uint64_t index = uint64_t(m.validation.size()) * uint64_t(m.options.data.windows_per_scene);
    TANDEM_ASSIGN_OR_RETURN(TrainingWindow w, m.validation_source->Window(index));
    m.validation.push_back(std::move(w));
  }
  ValidationReport r;
  try {
    internal::StreamScope scope(m.device, nullptr);
    torch::NoGradGuard no_grad;
    m.module->eval();
    for (const TrainingWindow& w : m.validation) {
      Forward f = m.Run(w);
      r.loss += f.loss.item<double>();
      const DepthMap depth = internal::TensorToImage(f.depth);
      auto metrics = eval::ComputeDepthMetrics(w.depth, depth);
      if (!metrics.ok()) continue;
      r.abs_m += metrics->abs_m;
      r.a1 += metrics->a1;
      ++r.windows;
    }
    m.module->train();
  } catch (const std::exception& e) {
    m.module->train();
    return Internal(std::string("validation failed: ") + e.what());
  }
  if (r.windows > 0) {
    r.loss /= double(r.windows);
    r.abs_m /= double(r.windows);
    r.a1 /= double(r.windows);
  }
  return r;
}

Status Trainer::SaveCheckpoint() {
  Impl& m = *impl_;
  internal::TensorFile file;
  file.metadata = RunMetadata(m.options);
  file.metadata["format"] = kCheckpointFormat;
  file.metadata["format_version"] = std::to_string(kCheckpointVersion);
  file.metadata["step"] = std::to_string(m.step);
  file.metadata["torch_version"] = TORCH_VERSION;
  try {
    torch::NoGradGuard no_grad;
    auto host = [](const torch::Tensor& t) { return t.detach().to(torch::kCPU).contiguous(); };
    for (size_t i = 0; i < m.params.size(); ++i) {
      file.tensors["model/" + m.names[i]] = host(m.params[i]);
      file.tensors["adam.m/" + m.names[i]] = host(m.adam_m[i]);
      file.tensors["adam.v/" + m.names[i]] = host(m.adam_v[i]);
    }
    for (const auto& b : m.module->named_buffers()) file.tensors["model/" + b.key()] = host(b.value());
  } catch (const std::exception& e) {
    return Internal(std::string("copying the training state failed: ") + e.what());
  }
  return internal::WriteTensorFile(m.CheckpointPath(), file);
}

MvsWeights Trainer::weights() const { return internal::ModuleWeights(impl_->module); }

Status Trainer::ExportWeights(const std::string& path, WeightStorage storage) const {
  const Impl& m = *impl_;
  MvsOptions cpu = m.options.model;
  cpu.device = "cpu";
  MvsWeights folded;
  try {
    internal::CvaMvsNetModule copy(cpu);
    TANDEM_RETURN_IF_ERROR(internal::LoadWeights(copy, weights().impl()));
    copy->FoldBatchNorm();
    folded = internal::ModuleWeights(copy);
  } catch (const std::exception& e) {
    return Internal(std::string("folding batch norm failed: ") + e.what());
  }
  return SaveWeightFile(path, folded, m.options.model, storage,
                        {{"training_step", std::to_string(m.step)},
                         {"training_data_seed", std::to_string(m.options.data_seed)},
                         {"training_planned_steps", std::to_string(m.options.planned_steps)},
                         {"training_size", std::to_string(m.options.data.width) + "x" + std::to_string(m.options.data.height)}});
}

}  // namespace tandem::mvs
