#include "tandem/service/mvs_depth_source.h"

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <map>
#include <mutex>
#include <sstream>

#ifdef TANDEM_SERVICE_HAVE_MVS
#include "tandem/mvs/cva_mvsnet.h"
#include "tandem/mvs/depth_range.h"
#include "tandem/mvs/mvs_device.h"
#include "tandem/mvs/weight_file.h"
#endif

namespace tandem::service {

namespace {
std::string KfName(uint64_t id) { return "kf " + std::to_string(id); }
}  // namespace

Status MvsDepthOptions::Validate() const {
  auto size_ok = [](int w, int h, bool zero_ok) {
    if (zero_ok && w == 0 && h == 0) return true;
    return w > 0 && h > 0 && w % 32 == 0 && h % 32 == 0;
  };
  if (!size_ok(cpu_width, cpu_height, false)) {
    return InvalidArgument("mvs.cpu_width x mvs.cpu_height = " + std::to_string(cpu_width) + "x" +
                           std::to_string(cpu_height) + ": both must be positive multiples of 32");
  }
  if (!size_ok(cuda_width, cuda_height, true)) {
    return InvalidArgument("mvs.cuda_width x mvs.cuda_height = " + std::to_string(cuda_width) + "x" +
                           std::to_string(cuda_height) + ": both 0 (camera size) or positive multiples of 32");
  }
  if (num_views < 2 || num_views > 32) return InvalidArgument("mvs.num_views must be in [2, 32]");
  if (device != "auto" && device != "cpu" && device != "cuda" && device.rfind("cuda:", 0) != 0) {
    return InvalidArgument("mvs.device \"" + device + "\": expected auto, cpu, cuda or cuda:N");
  }
  if (!(std::isfinite(depth_min_m) && depth_min_m > 0)) return InvalidArgument("mvs.depth_min_m must be > 0");
  if (!(std::isfinite(initial_sparse_factor) && initial_sparse_factor > 1)) {
    return InvalidArgument("mvs.initial_sparse_factor must be > 1");
  }
  if (!(std::isfinite(follow_factor) && follow_factor > 1)) return InvalidArgument("mvs.follow_factor must be > 1");
  if (!(std::isfinite(fallback_mean_sparse_depth) && fallback_mean_sparse_depth >= 0)) {
    return InvalidArgument("mvs.fallback_mean_sparse_depth must be >= 0");
  }
  return Status::Ok();
}

std::string DefaultMvsWeightsPath(const std::string& device) {
  if (const char* env = std::getenv("TANDEM_MVS_WEIGHTS"); env != nullptr && *env != '\0') return env;
  const std::string relative =
      device == "cpu" ? kDefaultCpuMvsWeightsRelativePath : kDefaultCudaMvsWeightsRelativePath;
#ifdef TANDEM_SERVICE_SOURCE_DIR
  const std::string built = std::string(TANDEM_SERVICE_SOURCE_DIR) + "/" + relative;
  std::error_code ec;
  if (std::filesystem::exists(built, ec)) return built;
#endif
  return relative;
}

StatusOr<MvsResampling> ComputeMvsResampling(const PinholeCamera& camera, int width, int height) {
  TANDEM_RETURN_IF_ERROR(camera.Validate());
  if (width <= 0 || height <= 0 || width % 32 != 0 || height % 32 != 0) {
    return InvalidArgument("network size " + std::to_string(width) + "x" + std::to_string(height) +
                           " is not a positive multiple of 32");
  }
  MvsResampling r;
  r.scale = std::max(double(width) / camera.width, double(height) / camera.height);
  const int scaled_w = std::max(width, int(std::lround(camera.width * r.scale)));
  const int scaled_h = std::max(height, int(std::lround(camera.height * r.scale)));
  r.crop_x = (scaled_w - width) / 2;
  r.crop_y = (scaled_h - height) / 2;
  // Pixel centres at integers: x_new = (x + 0.5) s - 0.5 - crop.
  r.camera.fx = camera.fx * r.scale;
  r.camera.fy = camera.fy * r.scale;
  r.camera.cx = (camera.cx + 0.5) * r.scale - 0.5 - r.crop_x;
  r.camera.cy = (camera.cy + 0.5) * r.scale - 0.5 - r.crop_y;
  r.camera.width = width;
  r.camera.height = height;
  return r;
}

ImageRgb ResampleImage(const ImageRgb& image, const MvsResampling& r) {
  ImageRgb out(r.camera.width, r.camera.height);
  const double inv = 1.0 / r.scale;
  for (int y = 0; y < out.height(); ++y) {
    const double sy = (y + r.crop_y + 0.5) * inv - 0.5;
    const int y0 = std::clamp(int(std::floor(sy)), 0, image.height() - 1);
    const int y1 = std::min(y0 + 1, image.height() - 1);
    const double fy = std::clamp(sy - std::floor(sy), 0.0, 1.0);
    for (int x = 0; x < out.width(); ++x) {
      const double sx = (x + r.crop_x + 0.5) * inv - 0.5;
      const int x0 = std::clamp(int(std::floor(sx)), 0, image.width() - 1);
      const int x1 = std::min(x0 + 1, image.width() - 1);
      const double fx = std::clamp(sx - std::floor(sx), 0.0, 1.0);
      const Rgb8 a = image(x0, y0), b = image(x1, y0), c = image(x0, y1), d = image(x1, y1);
      auto mix = [&](uint8_t va, uint8_t vb, uint8_t vc, uint8_t vd) {
        const double v = (1 - fy) * ((1 - fx) * va + fx * vb) + fy * ((1 - fx) * vc + fx * vd);
        return uint8_t(std::clamp(std::lround(v), 0L, 255L));
      };
      out(x, y) = {mix(a.r, b.r, c.r, d.r), mix(a.g, b.g, c.g, d.g), mix(a.b, b.b, c.b, d.b)};
    }
  }
  return out;
}

#ifdef TANDEM_SERVICE_HAVE_MVS

bool CvaMvsNetAvailable() { return true; }

struct MvsEngine::Impl {
  std::mutex mutex;  // one user of the networks at a time
  mvs::WeightFile file;
  std::map<int, std::unique_ptr<mvs::CvaMvsNet>> nets;  // by view count (same weights)
  StatusOr<mvs::CvaMvsNet*> Net(int views) {
    auto it = nets.find(views);
    if (it != nets.end()) return it->second.get();
    mvs::MvsOptions o = file.options;
    o.num_views = views;
    TANDEM_ASSIGN_OR_RETURN(std::unique_ptr<mvs::CvaMvsNet> net, mvs::CvaMvsNet::Create(o, file.weights));
    return nets.emplace(views, std::move(net)).first->second.get();
  }
};

MvsEngine::~MvsEngine() = default;

StatusOr<std::shared_ptr<MvsEngine>> MvsEngine::Create(const MvsDepthOptions& options) {
  TANDEM_RETURN_IF_ERROR(options.Validate());
  std::shared_ptr<MvsEngine> e(new MvsEngine());
  e->options_ = options;
  const std::string device = ResolveMvsDevice(options.device);
  if (device != "cpu") {
    auto described = mvs::DeviceDescription(device);
    if (!described.ok()) return FailedPrecondition("mvs.device " + device + ": " + described.status().message());
  }
  if (e->options_.weights_path.empty()) e->options_.weights_path = DefaultMvsWeightsPath(device);
  const std::string& path = e->options_.weights_path;
  std::error_code ec;
  if (!std::filesystem::exists(path, ec)) {
    return NotFound("mvs.weights: no weight file at " + path +
                    " (set mvs.weights in the server config to a server/mvs/weights/*.safetensors file)");
  }
  e->device_ = device;
  auto file = mvs::LoadWeightFile(path);
  if (!file.ok()) return Status(file.status().code(), "mvs.weights: " + file.status().message());
  e->impl_ = std::make_unique<Impl>();
  e->impl_->file = std::move(*file);
  e->impl_->file.options.device = device;
  e->impl_->file.options.precision =
      (device != "cpu" && options.cuda_fp16) ? mvs::MvsPrecision::kFloat16 : mvs::MvsPrecision::kFloat32;
  // Build the full-window network now so a bad file or device fails at start.
  e->impl_->file.options.num_views = options.num_views;
  // What the engine takes on its GPU: the growth of LibTorch's reserved
  // memory on the device from here to the end of the warm-up (after a
  // reset, the peak starts at what is reserved now).
  int64_t reserved_before = -1;
  if (e->on_cuda() && mvs::ResetPeakMemory(device).ok()) {
    if (auto m = mvs::MemoryStats(device); m.ok()) reserved_before = m->peak_reserved_bytes;
  }
  auto net = e->impl_->Net(options.num_views);
  if (!net.ok()) return Status(net.status().code(), "mvs: " + net.status().message());
  if (e->on_cuda()) {
    TANDEM_RETURN_IF_ERROR(e->WarmUp());
    auto m = mvs::MemoryStats(device);
    if (reserved_before >= 0 && m.ok() && m->peak_reserved_bytes > reserved_before) {
      e->gpu_bytes_ = uint64_t(m->peak_reserved_bytes - reserved_before);
    }
  }
  return e;
}

std::string ResolveMvsDevice(const std::string& device) {
  if (device == "auto") return (mvs::BuiltWithCuda() && mvs::CudaDeviceCount() > 0) ? "cuda:0" : "cpu";
  if (device == "cuda") return "cuda:0";
  return device;
}

// The first call of each network for an image size runs eagerly while cuDNN
// times its algorithms, then captures a CUDA graph: about a second each on
// an H100, and a session's first windows have 2, 3, ... 7 views, one network
// each. Measured in a 1-session server benchmark before this warm-up: the
// mean window cost 648 ms against 9 ms in steady state. So on CUDA the
// engine runs the feature network and every view count once at start, at
// mvs.cuda_width x cuda_height, or 640x480 when the camera size is used (a
// session of another size warms up on its first windows).
Status MvsEngine::WarmUp() {
  const auto t0 = std::chrono::steady_clock::now();
  const int w = options_.cuda_width > 0 ? options_.cuda_width : 640;
  const int h = options_.cuda_height > 0 ? options_.cuda_height : 480;
  std::lock_guard<std::mutex> lock(impl_->mutex);
  TANDEM_ASSIGN_OR_RETURN(mvs::CvaMvsNet * full, impl_->Net(options_.num_views));
  ImageRgb image(w, h);
  for (int y = 0; y < h; ++y) {
    for (int x = 0; x < w; ++x) image(x, y) = Rgb8{uint8_t(x * 7 + y * 3), uint8_t(x ^ y), uint8_t(x * y)};
  }
  auto features = full->ComputeFeatures(image);
  if (!features.ok()) return Status(features.status().code(), "mvs warm-up: " + features.status().message());
  for (int views = 2; views <= options_.num_views; ++views) {
    TANDEM_ASSIGN_OR_RETURN(mvs::CvaMvsNet * net, impl_->Net(views));
    mvs::MvsWindow window;
    window.camera = PinholeCamera{0.8 * w, 0.8 * w, 0.5 * w - 0.5, 0.5 * h - 0.5, w, h};
    window.depth_min_m = 0.1;
    window.depth_max_m = 5.0;
    for (int v = 0; v < views; ++v) window.T_world_cam.push_back(SE3(Eigen::Quaterniond::Identity(), Vec3(0.05 * v, 0, 0)));
    auto out = net->PredictFromFeatures(window, std::vector<mvs::MvsFeatures>(size_t(views), *features));
    if (!out.ok()) return Status(out.status().code(), "mvs warm-up (" + std::to_string(views) + " views): " +
                                                          out.status().message());
  }
  // One keyframe's cached features: what the allocator holds for one more
  // set of them, once the feature network's first-call work (cuDNN search,
  // graph capture) is done.
  auto allocated = [&]() -> int64_t {
    auto m = mvs::MemoryStats(device_);
    return m.ok() ? m->allocated_bytes : -1;
  };
  const int64_t allocated_before = allocated();
  auto second = full->ComputeFeatures(image);
  if (!second.ok()) return Status(second.status().code(), "mvs warm-up: " + second.status().message());
  const int64_t allocated_after = allocated();
  if (allocated_before >= 0 && allocated_after > allocated_before) {
    feature_bytes_ = uint64_t(allocated_after - allocated_before);
  }
  std::fprintf(stderr, "tandem_server: CVA-MVSNet warmed up on %s at %dx%d for 2-%d views in %.1f s\n",
               device_.c_str(), w, h, options_.num_views,
               std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count());
  return Status::Ok();
}

std::string MvsEngine::Describe() const {
  std::ostringstream os;
  os << "CVA-MVSNet on " << device_ << " ("
     << mvs::MvsPrecisionName(impl_->file.options.precision) << ", up to " << options_.num_views << " views, ";
  if (on_cuda()) {
    if (options_.cuda_width > 0) os << options_.cuda_width << "x" << options_.cuda_height;
    else os << "camera size cropped to multiples of 32";
  } else {
    os << options_.cpu_width << "x" << options_.cpu_height << " (CPU, reduced resolution)";
  }
  os << "), weights " << options_.weights_path;
  return os.str();
}

StatusOr<MvsResampling> MvsEngine::ResamplingFor(const PinholeCamera& camera) const {
  if (!on_cuda()) return ComputeMvsResampling(camera, options_.cpu_width, options_.cpu_height);
  if (options_.cuda_width > 0) return ComputeMvsResampling(camera, options_.cuda_width, options_.cuda_height);
  // Crop only: the largest multiples of 32 inside the camera.
  const int w = camera.width / 32 * 32, h = camera.height / 32 * 32;
  if (w == 0 || h == 0) {
    return InvalidArgument("camera " + std::to_string(camera.width) + "x" + std::to_string(camera.height) +
                           " is smaller than 32 pixels on a side");
  }
  TANDEM_ASSIGN_OR_RETURN(MvsResampling r, ComputeMvsResampling(camera, w, h));
  return r;
}

struct CvaMvsNetDepthSource::State {
  std::map<uint64_t, mvs::MvsFeatures> features;
  std::map<uint64_t, std::shared_ptr<const ImageRgb>> images;  // resampled, for colour fusion
  mvs::DepthRangeRule range;
  explicit State(const mvs::DepthRangeOptions& o) : range(o) {}
};

CvaMvsNetDepthSource::~CvaMvsNetDepthSource() = default;

StatusOr<std::unique_ptr<CvaMvsNetDepthSource>> CvaMvsNetDepthSource::Create(std::shared_ptr<MvsEngine> engine,
                                                                             const PinholeCamera& camera) {
  if (!engine) return FailedPrecondition("cva_mvsnet depth source: no MVS engine");
  std::unique_ptr<CvaMvsNetDepthSource> s(new CvaMvsNetDepthSource());
  auto r = engine->ResamplingFor(camera);
  if (!r.ok()) return InvalidArgument("cva_mvsnet: " + r.status().message());
  s->resampling_ = *r;
  mvs::DepthRangeOptions ro;
  ro.depth_min_m = engine->options().depth_min_m;
  ro.initial_sparse_factor = engine->options().initial_sparse_factor;
  ro.follow_factor = engine->options().follow_factor;
  TANDEM_RETURN_IF_ERROR(ro.Validate());
  s->state_ = std::make_unique<State>(ro);
  s->engine_ = std::move(engine);
  return s;
}

size_t CvaMvsNetDepthSource::num_cached_features() const { return state_->features.size(); }

Status CvaMvsNetDepthSource::OnKeyframe(const WindowKeyframe& kf) {
  if (!kf.image) return InvalidArgument(KfName(kf.id) + ": no decoded image");
  if (state_->features.count(kf.id)) return Status::Ok();
  auto small = std::make_shared<const ImageRgb>(ResampleImage(*kf.image, resampling_));
  MvsEngine::Impl& e = engine_->impl();
  std::lock_guard<std::mutex> lock(e.mutex);
  TANDEM_ASSIGN_OR_RETURN(mvs::CvaMvsNet * net, e.Net(engine_->options().num_views));
  auto f = net->ComputeFeatures(*small);
  if (!f.ok()) return Status(f.status().code(), KfName(kf.id) + ": " + f.status().message());
  state_->features[kf.id] = std::move(*f);
  state_->images[kf.id] = std::move(small);
  return Status::Ok();
}

void CvaMvsNetDepthSource::Forget(uint64_t id) {
  state_->features.erase(id);
  state_->images.erase(id);
}

StatusOr<WindowDepth> CvaMvsNetDepthSource::Estimate(const KeyframeWindow& window) {
  if (window.keyframes.size() < 2) {
    return FailedPrecondition("CVA-MVSNet needs a window of at least 2 keyframes (this one has " +
                              std::to_string(window.keyframes.size()) + ")");
  }
  const size_t ref = window.reference_index();
  // Sources: the members nearest the reference in the window, newest first
  // beyond the reference's neighbours (at most num_views - 1 of them).
  const int max_views = engine_->options().num_views;
  std::vector<size_t> members;
  for (size_t i = window.keyframes.size(); i-- > 0;) {
    if (i != ref && int(members.size()) + 1 < max_views) members.push_back(i);
  }
  std::sort(members.begin(), members.end());
  members.insert(std::upper_bound(members.begin(), members.end(), ref), ref);
  // Features of members stored before this source knew them (a loaded session).
  for (size_t i : members) {
    if (!state_->features.count(window.keyframes[i].id)) TANDEM_RETURN_IF_ERROR(OnKeyframe(window.keyframes[i]));
  }
  const WindowKeyframe& r = window.keyframes[ref];
  double mean_sparse = r.mean_sparse_depth;
  if (!(mean_sparse > 0)) {
    for (const WindowKeyframe& k : window.keyframes) {
      if (k.mean_sparse_depth > 0) mean_sparse = k.mean_sparse_depth;  // the newest known
    }
  }
  if (!(mean_sparse > 0)) mean_sparse = engine_->options().fallback_mean_sparse_depth;
  auto range = state_->range.Next(mean_sparse);
  if (!range.ok()) {
    return FailedPrecondition("depth range for " + KfName(r.id) + ": " + range.status().message() +
                              " (the client sends Keyframe.mean_sparse_depth)");
  }
  mvs::MvsWindow w;
  w.camera = resampling_.camera;
  w.depth_min_m = range->min_m;
  w.depth_max_m = range->max_m;
  std::vector<mvs::MvsFeatures> features;
  for (size_t i : members) {
    if (i == ref) w.reference_index = int(w.T_world_cam.size());
    w.T_world_cam.push_back(window.keyframes[i].T_world_cam);
    features.push_back(state_->features.at(window.keyframes[i].id));
  }
  MvsEngine::Impl& e = engine_->impl();
  StatusOr<mvs::MvsOutput> out = Internal("not run");
  {
    std::lock_guard<std::mutex> lock(e.mutex);
    TANDEM_ASSIGN_OR_RETURN(mvs::CvaMvsNet * net, e.Net(int(members.size())));
    out = net->PredictFromFeatures(w, features);
  }
  if (!out.ok()) return Status(out.status().code(), KfName(r.id) + ": " + out.status().message());
  WindowDepth d;
  d.depth = std::move(out->depth);
  d.confidence = std::move(out->confidence);
  d.camera = resampling_.camera;
  d.color = state_->images.at(r.id);
  float max_depth = 0;
  for (float v : d.depth.pixels()) {
    if (std::isfinite(v) && v > max_depth) max_depth = v;
  }
  d.predicted_max_depth = max_depth;
  state_->range.ObserveMax(max_depth);
  return d;
}

#else  // no LibTorch

bool CvaMvsNetAvailable() { return false; }

struct MvsEngine::Impl {};
struct CvaMvsNetDepthSource::State {};
MvsEngine::~MvsEngine() = default;
CvaMvsNetDepthSource::~CvaMvsNetDepthSource() = default;

StatusOr<std::shared_ptr<MvsEngine>> MvsEngine::Create(const MvsDepthOptions& options) {
  TANDEM_RETURN_IF_ERROR(options.Validate());
  return FailedPrecondition(
      "depth_source cva_mvsnet: this server was built without LibTorch, so CVA-MVSNet (server/mvs) is not "
      "available; install LibTorch (Debian: libtorch-dev) and rebuild, or use depth_source: sensor");
}
std::string MvsEngine::Describe() const { return "CVA-MVSNet unavailable"; }
std::string ResolveMvsDevice(const std::string& device) {
  if (device == "auto") return "cpu";
  if (device == "cuda") return "cuda:0";
  return device;
}
Status MvsEngine::WarmUp() { return FailedPrecondition("CVA-MVSNet unavailable"); }
StatusOr<MvsResampling> MvsEngine::ResamplingFor(const PinholeCamera&) const {
  return FailedPrecondition("CVA-MVSNet unavailable");
}
StatusOr<std::unique_ptr<CvaMvsNetDepthSource>> CvaMvsNetDepthSource::Create(std::shared_ptr<MvsEngine>,
                                                                             const PinholeCamera&) {
  return FailedPrecondition("CVA-MVSNet unavailable (built without LibTorch)");
}
size_t CvaMvsNetDepthSource::num_cached_features() const { return 0; }
Status CvaMvsNetDepthSource::OnKeyframe(const WindowKeyframe&) { return FailedPrecondition("CVA-MVSNet unavailable"); }
void CvaMvsNetDepthSource::Forget(uint64_t) {}
StatusOr<WindowDepth> CvaMvsNetDepthSource::Estimate(const KeyframeWindow&) {
  return FailedPrecondition("CVA-MVSNet unavailable (built without LibTorch)");
}

#endif

}  // namespace tandem::service
