#include "tandem/dataset/dataset.h"

#include <yaml-cpp/yaml.h>

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <sstream>

namespace tandem {
namespace fs = std::filesystem;

namespace {

// "timestamp relative/path" lines of TUM's rgb.txt / depth.txt.
struct StampedFile {
  double timestamp;
  std::string path;
};

StatusOr<std::vector<StampedFile>> ReadStampedList(const std::string& path) {
  std::ifstream in(path);
  if (!in) return NotFound("cannot open '" + path + "'");
  std::vector<StampedFile> out;
  std::string line;
  int n = 0;
  while (std::getline(in, line)) {
    ++n;
    if (!line.empty() && line.back() == '\r') line.pop_back();
    const size_t first = line.find_first_not_of(" \t");
    if (first == std::string::npos || line[first] == '#') continue;
    std::istringstream ss(line);
    StampedFile f;
    if (!(ss >> f.timestamp >> f.path) || !std::isfinite(f.timestamp)) {
      return DataLoss(path + ":" + std::to_string(n) + ": expected 'timestamp file', got '" + line + "'");
    }
    out.push_back(f);
  }
  return out;
}

// Index of the entry nearest to t in a list sorted by time, or -1 when none
// lies within max_diff.
long Nearest(const std::vector<StampedFile>& list, double t, double max_diff) {
  auto it = std::lower_bound(list.begin(), list.end(), t,
                             [](const StampedFile& f, double v) { return f.timestamp < v; });
  long best = -1;
  double best_diff = max_diff;
  for (auto c : {it, it == list.begin() ? it : it - 1}) {
    if (c == list.end()) continue;
    const double d = std::abs(c->timestamp - t);
    if (d <= best_diff) {
      best_diff = d;
      best = c - list.begin();
    }
  }
  return best;
}

// Ground-truth pose at time t by interpolation, if t lies within the
// trajectory and its neighbours are at most max_gap apart.
bool PoseAt(const Trajectory& gt, double t, double max_gap, SE3* pose) {
  if (gt.empty()) return false;
  auto it = std::lower_bound(gt.begin(), gt.end(), t,
                             [](const StampedPose& p, double v) { return p.timestamp < v; });
  // Exact matches (within rounding of the files' decimals) on either side.
  for (auto c : {it, it == gt.begin() ? gt.end() : it - 1}) {
    if (c != gt.end() && std::abs(c->timestamp - t) < 1e-6) {
      *pose = c->T_world_cam;
      return true;
    }
  }
  if (it == gt.begin() || it == gt.end()) return false;
  const StampedPose& a = *(it - 1);
  const StampedPose& b = *it;
  if (b.timestamp - a.timestamp > max_gap) return false;
  *pose = Interpolate(a.T_world_cam, b.T_world_cam, (t - a.timestamp) / (b.timestamp - a.timestamp));
  return true;
}

void FillGray(Frame* f) { f->gray = ToGray(f->rgb); }

ImageRgb GrayToRgb(const ImageF& g) {
  ImageRgb out(g.width(), g.height());
  for (size_t i = 0; i < g.size(); ++i) {
    const uint8_t v = static_cast<uint8_t>(std::clamp(g.data()[i] + 0.5f, 0.0f, 255.0f));
    out.data()[i] = {v, v, v};
  }
  return out;
}

// ----------------------------------------------------------------- TUM ----

class TumDataset : public Dataset {
 public:
  static StatusOr<std::unique_ptr<TumDataset>> Open(const std::string& root, const TumOptions& options,
                                                    std::string kind) {
    TANDEM_RETURN_IF_ERROR(options.camera.Validate());
    if (!(options.depth_scale > 0)) return InvalidArgument("TUM depth_scale must be positive");
    if (!fs::is_directory(root)) return NotFound("dataset folder '" + root + "' does not exist");
    auto ds = std::unique_ptr<TumDataset>(new TumDataset);
    ds->root_ = root;
    ds->options_ = options;
    ds->kind_ = std::move(kind);
    TANDEM_ASSIGN_OR_RETURN(ds->rgb_, ReadStampedList(root + "/rgb.txt"));
    if (ds->rgb_.empty()) return DataLoss("'" + root + "/rgb.txt' lists no images");
    std::sort(ds->rgb_.begin(), ds->rgb_.end(),
              [](const StampedFile& a, const StampedFile& b) { return a.timestamp < b.timestamp; });
    if (fs::exists(root + "/depth.txt")) {
      TANDEM_ASSIGN_OR_RETURN(ds->depth_, ReadStampedList(root + "/depth.txt"));
      std::sort(ds->depth_.begin(), ds->depth_.end(),
                [](const StampedFile& a, const StampedFile& b) { return a.timestamp < b.timestamp; });
    }
    if (fs::exists(root + "/groundtruth.txt")) {
      TANDEM_ASSIGN_OR_RETURN(ds->gt_, ReadTumTrajectory(root + "/groundtruth.txt"));
      std::sort(ds->gt_.begin(), ds->gt_.end(),
                [](const StampedPose& a, const StampedPose& b) { return a.timestamp < b.timestamp; });
    }
    return ds;
  }

  std::string kind() const override { return kind_; }
  const std::string& root() const override { return root_; }
  const PinholeCamera& camera() const override { return options_.camera; }
  size_t size() const override { return rgb_.size(); }
  double timestamp(size_t i) const override { return rgb_[i].timestamp; }
  const Trajectory& ground_truth() const override { return gt_; }
  void set_exposures(std::vector<double> e) { exposures_ = std::move(e); }

  StatusOr<Frame> Load(size_t i) const override {
    if (i >= rgb_.size()) return OutOfRange("frame " + std::to_string(i) + " of " + std::to_string(size()));
    Frame f;
    f.index = i;
    f.timestamp = rgb_[i].timestamp;
    TANDEM_ASSIGN_OR_RETURN(f.rgb, ReadPngRgb(root_ + "/" + rgb_[i].path));
    if (f.rgb.width() != options_.camera.width || f.rgb.height() != options_.camera.height) {
      return InvalidArgument("'" + root_ + "/" + rgb_[i].path + "' is " + std::to_string(f.rgb.width()) + "x" +
                             std::to_string(f.rgb.height()) + " but the camera is " +
                             std::to_string(options_.camera.width) + "x" + std::to_string(options_.camera.height));
    }
    FillGray(&f);
    const long d = Nearest(depth_, f.timestamp, options_.max_depth_time_diff_s);
    if (d >= 0) {
      TANDEM_ASSIGN_OR_RETURN(f.depth, ReadDepthPng(root_ + "/" + depth_[d].path, options_.depth_scale));
    }
    f.has_pose = PoseAt(gt_, f.timestamp, 0.1, &f.T_world_cam);
    if (i < exposures_.size()) f.exposure = exposures_[i];
    return f;
  }

 private:
  std::string root_, kind_;
  TumOptions options_;
  std::vector<StampedFile> rgb_, depth_;
  Trajectory gt_;
  std::vector<double> exposures_;
};

// --------------------------------------------------------------- EuRoC ----

StatusOr<SE3> ReadMatrix4(const YAML::Node& n, const std::string& where) {
  if (!n || !n["data"] || !n["data"].IsSequence() || n["data"].size() != 16) {
    return DataLoss(where + ": T_BS must have 16 values in 'data'");
  }
  Mat4 T;
  for (int k = 0; k < 16; ++k) T(k / 4, k % 4) = n["data"][k].as<double>();
  return SE3(T);
}

class EurocDataset : public Dataset {
 public:
  static StatusOr<std::unique_ptr<EurocDataset>> Open(const std::string& root, const EurocOptions& options) {
    const std::string cam_dir = root + "/mav0/" + options.camera;
    if (!fs::is_directory(cam_dir)) return NotFound("EuRoC camera folder '" + cam_dir + "' does not exist");
    auto ds = std::unique_ptr<EurocDataset>(new EurocDataset);
    ds->root_ = root;
    ds->cam_dir_ = cam_dir;
    TANDEM_ASSIGN_OR_RETURN(EurocCameraCalibration calib, ReadEurocSensorYaml(cam_dir + "/sensor.yaml"));
    TANDEM_ASSIGN_OR_RETURN(ds->rectifier_,
                            Rectifier::Create(calib.camera, options.width, options.height, options.policy));

    const std::string csv = cam_dir + "/data.csv";
    std::ifstream in(csv);
    if (!in) return NotFound("cannot open '" + csv + "'");
    std::string line;
    int n = 0;
    while (std::getline(in, line)) {
      ++n;
      if (!line.empty() && line.back() == '\r') line.pop_back();
      if (line.empty() || line[0] == '#') continue;
      const size_t comma = line.find(',');
      if (comma == std::string::npos) return DataLoss(csv + ":" + std::to_string(n) + ": expected 'timestamp,filename'");
      StampedFile f;
      const std::string stamp = line.substr(0, comma);
      char* end = nullptr;
      const long long ns = std::strtoll(stamp.c_str(), &end, 10);
      if (stamp.empty() || *end != '\0') {
        return DataLoss(csv + ":" + std::to_string(n) + ": bad time stamp '" + stamp + "'");
      }
      f.timestamp = ns * 1e-9;
      f.path = line.substr(comma + 1);
      f.path.erase(0, f.path.find_first_not_of(' '));
      ds->images_.push_back(f);
    }
    if (ds->images_.empty()) return DataLoss("'" + csv + "' lists no images");

    const std::string gt_csv = root + "/mav0/state_groundtruth_estimate0/data.csv";
    if (fs::exists(gt_csv)) {
      TANDEM_ASSIGN_OR_RETURN(Trajectory body, ReadEurocGroundTruth(gt_csv));
      for (StampedPose& p : body) p.T_world_cam = p.T_world_cam * calib.T_body_cam;
      ds->gt_ = std::move(body);
    }
    return ds;
  }

  // timestamp [ns], p_RS_R x y z [m], q_RS w x y z, ...
  static StatusOr<Trajectory> ReadEurocGroundTruth(const std::string& path) {
    std::ifstream in(path);
    if (!in) return NotFound("cannot open '" + path + "'");
    Trajectory t;
    std::string line;
    int n = 0;
    while (std::getline(in, line)) {
      ++n;
      if (line.empty() || line[0] == '#') continue;
      std::replace(line.begin(), line.end(), ',', ' ');
      std::istringstream ss(line);
      long long ns;
      double v[7];
      if (!(ss >> ns >> v[0] >> v[1] >> v[2] >> v[3] >> v[4] >> v[5] >> v[6])) {
        return DataLoss(path + ":" + std::to_string(n) + ": expected 'timestamp, p x y z, q w x y z, ...'");
      }
      t.push_back({ns * 1e-9, SE3(Eigen::Quaterniond(v[3], v[4], v[5], v[6]), Vec3(v[0], v[1], v[2]))});
    }
    return t;
  }

  std::string kind() const override { return "euroc"; }
  const std::string& root() const override { return root_; }
  const PinholeCamera& camera() const override { return rectifier_.target(); }
  size_t size() const override { return images_.size(); }
  double timestamp(size_t i) const override { return images_[i].timestamp; }
  const Trajectory& ground_truth() const override { return gt_; }
  const Rectifier* rectifier() const override { return &rectifier_; }

  StatusOr<Frame> Load(size_t i) const override {
    if (i >= images_.size()) return OutOfRange("frame " + std::to_string(i) + " of " + std::to_string(size()));
    const std::string path = cam_dir_ + "/data/" + images_[i].path;
    TANDEM_ASSIGN_OR_RETURN(ImageU8 raw, ReadPngGray(path));
    const PinholeCamera& K = rectifier_.raw().pinhole;
    if (raw.width() != K.width || raw.height() != K.height) {
      return InvalidArgument("'" + path + "' is " + std::to_string(raw.width()) + "x" + std::to_string(raw.height()) +
                             " but sensor.yaml says " + std::to_string(K.width) + "x" + std::to_string(K.height));
    }
    Frame f;
    f.index = i;
    f.timestamp = images_[i].timestamp;
    f.gray = rectifier_.Apply(ToFloat(raw));
    f.rgb = GrayToRgb(f.gray);
    f.has_pose = PoseAt(gt_, f.timestamp, 0.1, &f.T_world_cam);
    return f;
  }

 private:
  std::string root_, cam_dir_;
  Rectifier rectifier_;
  std::vector<StampedFile> images_;
  Trajectory gt_;
};

class DatasetSource : public FrameSource {
 public:
  DatasetSource(std::shared_ptr<const Dataset> ds, size_t first, size_t last)
      : ds_(std::move(ds)), next_(first), last_(std::min(last, ds_->size())) {}
  const PinholeCamera& camera() const override { return ds_->camera(); }
  const Rectifier* rectifier() const override { return ds_->rectifier(); }
  StatusOr<bool> Next(Frame* frame) override {
    if (next_ >= last_) return false;
    TANDEM_ASSIGN_OR_RETURN(*frame, ds_->Load(next_));
    ++next_;
    return true;
  }

 private:
  std::shared_ptr<const Dataset> ds_;
  size_t next_, last_;
};

}  // namespace

StatusOr<EurocCameraCalibration> ReadEurocSensorYaml(const std::string& path) {
  TANDEM_ASSIGN_OR_RETURN(std::string text, ReadFile(path));
  // OpenCV-style "%YAML:1.0" directives are not YAML 1.2; drop them.
  if (text.rfind("%YAML", 0) == 0) text.erase(0, text.find('\n'));
  YAML::Node y;
  try {
    y = YAML::Load(text);
  } catch (const YAML::Exception& e) {
    return DataLoss("'" + path + "' is not valid YAML: " + e.what());
  }
  EurocCameraCalibration c;
  try {
    const YAML::Node res = y["resolution"], intr = y["intrinsics"];
    if (!res || res.size() != 2) return DataLoss(path + ": 'resolution' must be [width, height]");
    if (!intr || intr.size() != 4) return DataLoss(path + ": 'intrinsics' must be [fu, fv, cu, cv]");
    c.camera.pinhole = {intr[0].as<double>(), intr[1].as<double>(), intr[2].as<double>(), intr[3].as<double>(),
                        res[0].as<int>(), res[1].as<int>()};
    const std::string model = y["camera_model"] ? y["camera_model"].as<std::string>() : "pinhole";
    if (model != "pinhole") return InvalidArgument(path + ": camera_model '" + model + "' is not supported (pinhole)");
    const std::string dist = y["distortion_model"] ? y["distortion_model"].as<std::string>() : "none";
    if (dist == "radial-tangential" || dist == "radtan") {
      c.camera.model = DistortionModel::kRadTan;
    } else if (dist == "equidistant") {
      c.camera.model = DistortionModel::kEquidistant;
    } else if (dist == "none") {
      c.camera.model = DistortionModel::kNone;
    } else {
      return InvalidArgument(path + ": distortion_model '" + dist + "' is not supported");
    }
    if (c.camera.model != DistortionModel::kNone) {
      for (const YAML::Node& k : y["distortion_coefficients"]) c.camera.coeffs.push_back(k.as<double>());
    }
    if (y["T_BS"]) {
      TANDEM_ASSIGN_OR_RETURN(c.T_body_cam, ReadMatrix4(y["T_BS"], path));
    }
  } catch (const YAML::Exception& e) {
    return DataLoss(path + ": " + e.what());
  }
  Status valid = c.camera.Validate();
  if (!valid.ok()) return InvalidArgument(path + ": " + valid.message());
  return c;
}

StatusOr<std::unique_ptr<Dataset>> OpenEuroc(const std::string& root, const EurocOptions& options) {
  TANDEM_ASSIGN_OR_RETURN(auto ds, EurocDataset::Open(root, options));
  return std::unique_ptr<Dataset>(std::move(ds));
}

StatusOr<std::unique_ptr<Dataset>> OpenTum(const std::string& root, const TumOptions& options) {
  TANDEM_ASSIGN_OR_RETURN(auto ds, TumDataset::Open(root, options, "tum"));
  return std::unique_ptr<Dataset>(std::move(ds));
}

StatusOr<std::unique_ptr<Dataset>> OpenSynthetic(const std::string& root) {
  const std::string meta = root + "/sequence.yaml";
  if (!fs::exists(meta)) return NotFound("'" + meta + "' does not exist (not a synthetic sequence)");
  TumOptions opt;
  try {
    const YAML::Node y = YAML::LoadFile(meta);
    if (!y["format"] || y["format"].as<std::string>() != "tandem-synthetic") {
      return DataLoss(meta + ": 'format' must be tandem-synthetic");
    }
    const int version = y["version"] ? y["version"].as<int>() : 0;
    if (version != 1) return DataLoss(meta + ": unsupported version " + std::to_string(version) + " (expected 1)");
    for (const char* key : {"width", "height", "fx", "fy", "cx", "cy", "depth_scale"}) {
      if (!y[key]) return DataLoss(meta + ": missing key '" + key + "'");
    }
    opt.camera = {y["fx"].as<double>(), y["fy"].as<double>(), y["cx"].as<double>(), y["cy"].as<double>(),
                  y["width"].as<int>(), y["height"].as<int>()};
    opt.depth_scale = y["depth_scale"].as<double>();
  } catch (const YAML::Exception& e) {
    return DataLoss(meta + ": " + e.what());
  }
  TANDEM_ASSIGN_OR_RETURN(auto ds, TumDataset::Open(root, opt, "synthetic"));
  const std::string exposure = root + "/exposure.txt";
  if (fs::exists(exposure)) {
    TANDEM_ASSIGN_OR_RETURN(std::vector<StampedFile> list, ReadStampedList(exposure));
    std::vector<double> gains;
    for (const StampedFile& e : list) {
      try {
        gains.push_back(std::stod(e.path));
      } catch (...) {
        return DataLoss(exposure + ": bad gain '" + e.path + "'");
      }
    }
    ds->set_exposures(std::move(gains));
  }
  return std::unique_ptr<Dataset>(std::move(ds));
}

StatusOr<std::unique_ptr<Dataset>> OpenDataset(const std::string& root, const TumOptions& tum) {
  if (!fs::is_directory(root)) return NotFound("dataset folder '" + root + "' does not exist");
  if (fs::is_directory(root + "/mav0")) return OpenEuroc(root);
  if (fs::exists(root + "/sequence.yaml")) return OpenSynthetic(root);
  if (fs::exists(root + "/rgb.txt")) return OpenTum(root, tum);
  return InvalidArgument("'" + root + "' is no known dataset layout (expected mav0/, sequence.yaml or rgb.txt)");
}

std::unique_ptr<FrameSource> MakeDatasetSource(std::shared_ptr<const Dataset> dataset, size_t first, size_t last) {
  return std::make_unique<DatasetSource>(std::move(dataset), first, last);
}

}  // namespace tandem
