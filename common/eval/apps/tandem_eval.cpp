// tandem_eval: trajectory, depth and mesh evaluation from the command line.
// Thin: parses flags, reads files, calls tandem_eval (the library), prints a
// table and writes JSON / PNG. Exit codes: 0 ok, 1 evaluation failed,
// 2 bad usage or unreadable input.
#include <algorithm>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <map>
#include <set>
#include <sstream>
#include <string>
#include <vector>

#include "tandem/common/config.h"
#include "tandem/common/io.h"
#include "tandem/common/mesh.h"
#include "tandem/eval/depth_metrics.h"
#include "tandem/eval/mesh_metrics.h"
#include "tandem/eval/report.h"
#include "tandem/eval/trajectory_io.h"
#include "tandem/eval/trajectory_metrics.h"
#include "tandem/eval/trajectory_plot.h"

namespace fs = std::filesystem;
using namespace tandem;
using namespace tandem::eval;

namespace {

constexpr int kExitOk = 0;
constexpr int kExitFailed = 1;
constexpr int kExitUsage = 2;

const char* const kUsage =
    "usage:\n"
    "  tandem_eval traj --ref GT --est EST [--align sim3|se3|none (sim3)] [--max-diff 0.01]\n"
    "                   [--t-offset 0] [--rpe-delta 1] [--ref-format F] [--est-format F]\n"
    "                   [--json out.json] [--plot out.png]\n"
    "      F: auto|tum|euroc|kitti (auto: .csv -> EuRoC, 12 columns -> KITTI, else TUM)\n"
    "  tandem_eval depth --gt-dir D --pred-dir D [--scale 5000] [--pred-png-scale S]\n"
    "                    [--median-scale | --given-scale S] [--min-depth M] [--max-depth M] [--json out.json]\n"
    "      PNG files of the same name in both folders; --scale: PNG units per metre\n"
    "  tandem_eval mesh --gt gt.ply --pred pred.ply [--threshold 0.05] [--samples-per-m2 20000 | --samples N]\n"
    "                   [--sequence DIR [--frame-step 1] [--abs-tol 0.02] [--rel-tol 0.02]] [--json out.json]\n"
    "      --sequence: restrict completion to GT surface seen by DIR's depth frames\n"
    "      (DIR/sequence.yaml: fx fy cx cy width height depth_scale; DIR/depth/*.png or DIR/depth.txt;\n"
    "       DIR/groundtruth.txt with T_world_cam)\n";

// A usage error: message names the flag or path.
struct UsageError {
  std::string message;
};

class Flags {
 public:
  // `value_flags` take one argument, `switch_flags` none.
  static Flags Parse(int argc, char** argv, int first, const std::set<std::string>& value_flags,
                     const std::set<std::string>& switch_flags) {
    Flags f;
    for (int i = first; i < argc; ++i) {
      const std::string arg = argv[i];
      if (switch_flags.count(arg)) {
        f.values_[arg] = "1";
      } else if (value_flags.count(arg)) {
        if (i + 1 >= argc) throw UsageError{"flag " + arg + " needs a value"};
        f.values_[arg] = argv[++i];
      } else {
        throw UsageError{"unknown flag or argument '" + arg + "'"};
      }
    }
    return f;
  }
  bool Has(const std::string& flag) const { return values_.count(flag) > 0; }
  std::string Required(const std::string& flag) const {
    auto it = values_.find(flag);
    if (it == values_.end()) throw UsageError{"missing required flag " + flag};
    return it->second;
  }
  std::string String(const std::string& flag, const std::string& fallback) const {
    auto it = values_.find(flag);
    return it == values_.end() ? fallback : it->second;
  }
  double Double(const std::string& flag, double fallback) const {
    auto it = values_.find(flag);
    if (it == values_.end()) return fallback;
    char* end = nullptr;
    const double v = std::strtod(it->second.c_str(), &end);
    if (it->second.empty() || *end != '\0' || !std::isfinite(v)) {
      throw UsageError{"flag " + flag + " expects a number, got '" + it->second + "'"};
    }
    return v;
  }
  long Int(const std::string& flag, long fallback, long min_value) const {
    auto it = values_.find(flag);
    if (it == values_.end()) return fallback;
    char* end = nullptr;
    const long v = std::strtol(it->second.c_str(), &end, 10);
    if (it->second.empty() || *end != '\0' || v < min_value) {
      throw UsageError{"flag " + flag + " expects an integer >= " + std::to_string(min_value) + ", got '" +
                       it->second + "'"};
    }
    return v;
  }

 private:
  std::map<std::string, std::string> values_;
};

void RequireFile(const std::string& flag, const std::string& path) {
  std::error_code ec;
  if (!fs::is_regular_file(path, ec)) throw UsageError{flag + ": no such file '" + path + "'"};
}
void RequireDir(const std::string& flag, const std::string& path) {
  std::error_code ec;
  if (!fs::is_directory(path, ec)) throw UsageError{flag + ": no such directory '" + path + "'"};
}

// Turns a failed read of a user-given file into a usage error naming the flag.
template <typename T>
T ValueOrUsage(StatusOr<T> v, const std::string& flag) {
  if (!v.ok()) throw UsageError{flag + ": " + v.status().message()};
  return std::move(v).value();
}

int ReportFailure(const Status& s) {
  std::fprintf(stderr, "tandem_eval: %s\n", s.ToString().c_str());
  return kExitFailed;
}

void WriteOutput(const std::string& flag, const std::string& path, const std::string& contents) {
  const Status s = WriteFile(path, contents);
  if (!s.ok()) throw UsageError{flag + ": cannot write '" + path + "': " + s.message()};
}

TrajectoryFormat ParseFormat(const std::string& flag, const std::string& name) {
  for (TrajectoryFormat f : {TrajectoryFormat::kAuto, TrajectoryFormat::kTum, TrajectoryFormat::kEurocCsv,
                             TrajectoryFormat::kKitti}) {
    if (name == TrajectoryFormatName(f)) return f;
  }
  throw UsageError{"flag " + flag + ": format '" + name + "' is not one of auto, tum, euroc, kitti"};
}

int RunTrajectory(const Flags& flags) {
  const std::string ref_path = flags.Required("--ref"), est_path = flags.Required("--est");
  RequireFile("--ref", ref_path);
  RequireFile("--est", est_path);
  TrajectoryEvalOptions options;
  auto mode = ParseAlignmentMode(flags.String("--align", "sim3"));
  if (!mode.ok()) throw UsageError{"flag --align: " + mode.status().message()};
  options.alignment = *mode;
  options.max_time_diff_s = flags.Double("--max-diff", kDefaultMaxTimeDiffS);
  options.est_time_offset_s = flags.Double("--t-offset", 0.0);
  options.rpe_delta_frames = int(flags.Int("--rpe-delta", kDefaultRpeDeltaFrames, 1));
  if (options.max_time_diff_s < 0) throw UsageError{"flag --max-diff must be >= 0"};
  const LoadedTrajectory ref =
      ValueOrUsage(ReadTrajectory(ref_path, ParseFormat("--ref-format", flags.String("--ref-format", "auto"))), "--ref");
  const LoadedTrajectory est =
      ValueOrUsage(ReadTrajectory(est_path, ParseFormat("--est-format", flags.String("--est-format", "auto"))), "--est");
  if (ref.has_timestamps != est.has_timestamps) {
    throw UsageError{"--ref and --est: one file has time stamps and the other (KITTI format) has none"};
  }
  if (!ref.has_timestamps && ref.poses.size() != est.poses.size()) {
    throw UsageError{"--ref and --est: KITTI files without time stamps must have equally many poses (" +
                     std::to_string(ref.poses.size()) + " vs " + std::to_string(est.poses.size()) + ")"};
  }
  auto eval = EvaluateTrajectory(ref.poses, est.poses, options);
  if (!eval.ok()) return ReportFailure(eval.status());

  std::printf("reference %s (%s)\nestimate  %s (%s)\n", ref_path.c_str(), TrajectoryFormatName(ref.format),
              est_path.c_str(), TrajectoryFormatName(est.format));
  std::fputs(TrajectoryReportTable(*eval).c_str(), stdout);
  if (flags.Has("--json")) WriteOutput("--json", flags.Required("--json"), TrajectoryReportJson(*eval));
  if (flags.Has("--plot")) {
    TrajectoryPlotOptions plot;
    char title[160];
    std::snprintf(title, sizeof(title), "ATE RMSE %.4f m (%s, %zu poses)", eval->ate.translation_m.rmse,
                  AlignmentModeName(eval->ate.alignment), eval->pairs.size());
    plot.title = title;
    // The whole reference over the time span the estimate was matched in.
    const double t0 = eval->ref_matched.front().timestamp, t1 = eval->ref_matched.back().timestamp;
    Trajectory ref_span;
    for (const StampedPose& p : ref.poses) {
      if (p.timestamp >= std::min(t0, t1) && p.timestamp <= std::max(t0, t1)) ref_span.push_back(p);
    }
    auto image = PlotTrajectories(ref_span, eval->est_aligned, plot);
    if (!image.ok()) return ReportFailure(image.status());
    const Status s = WritePng(flags.Required("--plot"), *image);
    if (!s.ok()) throw UsageError{"--plot: " + s.message()};
  }
  return kExitOk;
}

int RunDepth(const Flags& flags) {
  const std::string gt_dir = flags.Required("--gt-dir"), pred_dir = flags.Required("--pred-dir");
  RequireDir("--gt-dir", gt_dir);
  RequireDir("--pred-dir", pred_dir);
  const double png_scale = flags.Double("--scale", 5000.0);
  const double pred_png_scale = flags.Double("--pred-png-scale", png_scale);
  if (png_scale <= 0 || pred_png_scale <= 0) throw UsageError{"flags --scale/--pred-png-scale must be > 0"};
  DepthEvalOptions options;
  if (flags.Has("--median-scale") && flags.Has("--given-scale")) {
    throw UsageError{"flags --median-scale and --given-scale exclude each other"};
  }
  if (flags.Has("--median-scale")) options.scaling = DepthScaling::kMedian;
  if (flags.Has("--given-scale")) {
    options.scaling = DepthScaling::kGiven;
    options.scale = flags.Double("--given-scale", 1.0);
  }
  options.min_depth_m = flags.Double("--min-depth", options.min_depth_m);
  options.max_depth_m = flags.Double("--max-depth", options.max_depth_m);
  if (const Status s = options.Validate(); !s.ok()) throw UsageError{s.message()};

  std::vector<std::string> names;
  for (const auto& entry : fs::directory_iterator(gt_dir)) {
    if (entry.is_regular_file() && entry.path().extension() == ".png") names.push_back(entry.path().filename());
  }
  std::sort(names.begin(), names.end());
  if (names.empty()) throw UsageError{"--gt-dir: no .png files in '" + gt_dir + "'"};
  DepthMetricsAccumulator acc;
  std::vector<std::string> used;
  size_t missing = 0, skipped = 0;
  for (const std::string& name : names) {
    const std::string pred_path = (fs::path(pred_dir) / name).string();
    if (!fs::exists(pred_path)) {
      ++missing;
      continue;
    }
    const DepthMap gt = ValueOrUsage(ReadDepthPng((fs::path(gt_dir) / name).string(), png_scale), "--gt-dir");
    const DepthMap pred = ValueOrUsage(ReadDepthPng(pred_path, pred_png_scale), "--pred-dir");
    auto m = ComputeDepthMetrics(gt, pred, options);
    if (!m.ok()) {
      std::fprintf(stderr, "tandem_eval: skipping %s: %s\n", name.c_str(), m.status().message().c_str());
      ++skipped;
      continue;
    }
    acc.Add(*m);
    used.push_back(name);
  }
  if (acc.num_images() == 0) {
    return ReportFailure(FailedPrecondition("no image pair could be evaluated (" + std::to_string(missing) +
                                            " predictions missing, " + std::to_string(skipped) + " without overlap)"));
  }
  std::fputs(DepthReportTable(acc).c_str(), stdout);
  if (missing) std::printf("%zu ground-truth images have no prediction\n", missing);
  if (flags.Has("--json")) WriteOutput("--json", flags.Required("--json"), DepthReportJson(acc, used));
  return kExitOk;
}

// Depth frames of a synthetic sequence folder with their poses.
std::vector<DepthView> ReadSequenceViews(const std::string& dir, long frame_step) {
  RequireDir("--sequence", dir);
  const std::string yaml = (fs::path(dir) / "sequence.yaml").string();
  RequireFile("--sequence", yaml);
  ConfigReader cfg = ValueOrUsage(ConfigReader::FromFile(yaml), "--sequence");
  PinholeCamera camera;
  double depth_scale = 5000.0;
  for (const auto& [key, value] : {std::pair{"fx", &camera.fx}, std::pair{"fy", &camera.fy},
                                   std::pair{"cx", &camera.cx}, std::pair{"cy", &camera.cy}}) {
    if (!cfg.Has(key)) throw UsageError{"--sequence: " + cfg.Where(key) + " is missing"};
    const Status s = cfg.Get(key, value, -1e6, 1e6);
    if (!s.ok()) throw UsageError{"--sequence: " + s.message()};
  }
  for (const auto& [key, value] : {std::pair{"width", &camera.width}, std::pair{"height", &camera.height}}) {
    if (!cfg.Has(key)) throw UsageError{"--sequence: " + cfg.Where(key) + " is missing"};
    const Status s = cfg.Get(key, value, 1, 100000);
    if (!s.ok()) throw UsageError{"--sequence: " + s.message()};
  }
  if (const Status s = cfg.Get("depth_scale", &depth_scale, 1e-6, 1e9); !s.ok()) {
    throw UsageError{"--sequence: " + s.message()};
  }
  const std::string gt_path = (fs::path(dir) / "groundtruth.txt").string();
  RequireFile("--sequence", gt_path);
  const Trajectory poses = ValueOrUsage(ReadTumTrajectory(gt_path), "--sequence");
  if (poses.empty()) throw UsageError{"--sequence: '" + gt_path + "' has no poses"};

  // (depth file, pose index): from depth.txt time stamps when present, else
  // depth/*.png in name order paired with the poses in order.
  std::vector<std::pair<std::string, size_t>> frames;
  const std::string depth_txt = (fs::path(dir) / "depth.txt").string();
  if (fs::exists(depth_txt)) {
    Trajectory stamps;
    std::vector<std::string> files;
    std::ifstream in(depth_txt);
    std::string line;
    while (std::getline(in, line)) {
      if (line.empty() || line[0] == '#') continue;
      std::istringstream ss(line);
      double t;
      std::string file;
      if (!(ss >> t >> file)) throw UsageError{"--sequence: malformed line in '" + depth_txt + "': " + line};
      stamps.push_back({t, SE3()});
      files.push_back(file);
    }
    const std::vector<IndexPair> pairs = AssociateTimestamps(poses, stamps, 0.02);
    for (const IndexPair& p : pairs) frames.emplace_back((fs::path(dir) / files[p.est]).string(), p.ref);
  } else {
    const std::string depth_dir = (fs::path(dir) / "depth").string();
    RequireDir("--sequence", depth_dir);
    std::vector<std::string> files;
    for (const auto& entry : fs::directory_iterator(depth_dir)) {
      if (entry.is_regular_file() && entry.path().extension() == ".png") files.push_back(entry.path().string());
    }
    std::sort(files.begin(), files.end());
    if (files.size() != poses.size()) {
      throw UsageError{"--sequence: " + std::to_string(files.size()) + " depth images but " +
                       std::to_string(poses.size()) + " poses, and no depth.txt to associate them"};
    }
    for (size_t i = 0; i < files.size(); ++i) frames.emplace_back(files[i], i);
  }
  if (frames.empty()) throw UsageError{"--sequence: no depth frame associates with a pose"};
  std::vector<DepthView> views;
  for (size_t i = 0; i < frames.size(); i += size_t(frame_step)) {
    DepthView v;
    v.camera = camera;
    v.T_world_cam = poses[frames[i].second].T_world_cam;
    v.depth = ValueOrUsage(ReadDepthPng(frames[i].first, depth_scale), "--sequence");
    views.push_back(std::move(v));
  }
  return views;
}

int RunMesh(const Flags& flags) {
  const std::string gt_path = flags.Required("--gt"), pred_path = flags.Required("--pred");
  RequireFile("--gt", gt_path);
  RequireFile("--pred", pred_path);
  MeshEvalOptions options;
  options.threshold_m = flags.Double("--threshold", kDefaultCompletionThresholdM);
  options.sampling.samples_per_m2 = flags.Double("--samples-per-m2", kDefaultSamplesPerM2);
  options.sampling.target_count = size_t(flags.Int("--samples", 0, 1));
  if (const Status s = options.Validate(); !s.ok()) throw UsageError{s.message()};
  ObservationOptions observation;
  observation.abs_tolerance_m = flags.Double("--abs-tol", observation.abs_tolerance_m);
  observation.rel_tolerance = flags.Double("--rel-tol", observation.rel_tolerance);

  const TriangleMesh gt = ValueOrUsage(ReadPly(gt_path), "--gt");
  const TriangleMesh pred = ValueOrUsage(ReadPly(pred_path), "--pred");
  std::vector<DepthView> views;
  const bool observed_only = flags.Has("--sequence");
  if (observed_only) views = ReadSequenceViews(flags.Required("--sequence"), flags.Int("--frame-step", 1, 1));
  auto m = EvaluateMesh(gt, pred, options, observed_only ? &views : nullptr, observation);
  if (!m.ok()) return ReportFailure(m.status());
  std::fputs(MeshReportTable(*m, observed_only).c_str(), stdout);
  if (flags.Has("--json")) WriteOutput("--json", flags.Required("--json"), MeshReportJson(*m, observed_only));
  return kExitOk;
}

}  // namespace

int main(int argc, char** argv) {
  if (argc < 2 || std::string(argv[1]) == "--help" || std::string(argv[1]) == "-h") {
    std::fputs(kUsage, argc < 2 ? stderr : stdout);
    return argc < 2 ? kExitUsage : kExitOk;
  }
  const std::string command = argv[1];
  try {
    if (command == "traj") {
      return RunTrajectory(Flags::Parse(argc, argv, 2,
                                        {"--ref", "--est", "--align", "--max-diff", "--t-offset", "--rpe-delta",
                                         "--ref-format", "--est-format", "--json", "--plot"},
                                        {}));
    }
    if (command == "depth") {
      return RunDepth(Flags::Parse(argc, argv, 2,
                                   {"--gt-dir", "--pred-dir", "--scale", "--pred-png-scale", "--given-scale",
                                    "--min-depth", "--max-depth", "--json"},
                                   {"--median-scale"}));
    }
    if (command == "mesh") {
      return RunMesh(Flags::Parse(argc, argv, 2,
                                  {"--gt", "--pred", "--threshold", "--samples-per-m2", "--samples", "--sequence",
                                   "--frame-step", "--abs-tol", "--rel-tol", "--json"},
                                  {}));
    }
    throw UsageError{"unknown command '" + command + "' (expected traj, depth or mesh)"};
  } catch (const UsageError& e) {
    std::fprintf(stderr, "tandem_eval %s: error: %s\n%s", command.c_str(), e.message.c_str(), kUsage);
    return kExitUsage;
  }
}
