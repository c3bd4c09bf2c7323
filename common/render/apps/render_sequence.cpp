// Renders a synthetic sequence in the project's layout (see
// tandem/render/sequence.h).
//
//   tandem_render_sequence --out DIR [--seed N] [--frames N]
//       [--config configs/render/default.yaml] [--width W --height H]
//       [--preset clean|photometric] [--threads N]

#include <cerrno>
#include <cstdio>
#include <cstdlib>
#include <map>
#include <string>
#include <vector>

#include "tandem/common/config.h"
#include "tandem/render/sequence.h"

namespace {

using namespace tandem;
using namespace tandem::render;

constexpr const char* kUsage =
    "usage: tandem_render_sequence --out DIR [--seed N] [--frames N] [--config FILE.yaml]\n"
    "                              [--width W --height H] [--preset clean|photometric] [--threads N]\n"
    "  --out DIR      output directory (created if missing)\n"
    "  --seed N       scene/trajectory/noise seed (default 0)\n"
    "  --frames N     number of frames (default: the config's trajectory.num_frames)\n"
    "  --config FILE  preset file (default: none, built-in defaults)\n"
    "  --width W --height H  image size; the config's intrinsics are rescaled\n"
    "  --preset P     clean (no photometric effects) or photometric (the config's\n"
    "                 photometric section); default: the config's `preset`\n"
    "  --threads N    render threads (0 = all cores)\n";

Status ReadVector3(ConfigReader* section, const std::string& key, Eigen::Vector3d* v) {
  if (!section->Has(key)) return Status::Ok();
  std::vector<double> values;
  TANDEM_RETURN_IF_ERROR(section->Get(key, &values, 3));
  *v = Eigen::Vector3d(values[0], values[1], values[2]);
  return Status::Ok();
}

// Reads the preset file into options; `preset` receives its `preset` key.
Status ReadConfig(const std::string& path, SequenceOptions* o, std::string* preset) {
  TANDEM_ASSIGN_OR_RETURN(ConfigReader cfg, ConfigReader::FromFile(path));
  TANDEM_RETURN_IF_ERROR(cfg.GetChoice("preset", preset, {"clean", "photometric"}));

  ConfigReader camera = cfg.Section("camera");
  TANDEM_RETURN_IF_ERROR(camera.Get("width", &o->camera.width, 8, 16384));
  TANDEM_RETURN_IF_ERROR(camera.Get("height", &o->camera.height, 8, 16384));
  TANDEM_RETURN_IF_ERROR(camera.Get("fx", &o->camera.fx, 1.0, 1e5));
  TANDEM_RETURN_IF_ERROR(camera.Get("fy", &o->camera.fy, 1.0, 1e5));
  TANDEM_RETURN_IF_ERROR(camera.Get("cx", &o->camera.cx, -1e5, 1e5));
  TANDEM_RETURN_IF_ERROR(camera.Get("cy", &o->camera.cy, -1e5, 1e5));

  ConfigReader scene = cfg.Section("scene");
  TANDEM_RETURN_IF_ERROR(ReadVector3(&scene, "room_min_size_m", &o->scene.room_min_size_m));
  TANDEM_RETURN_IF_ERROR(ReadVector3(&scene, "room_max_size_m", &o->scene.room_max_size_m));
  TANDEM_RETURN_IF_ERROR(scene.Get("min_objects", &o->scene.min_objects, 0, 200));
  TANDEM_RETURN_IF_ERROR(scene.Get("max_objects", &o->scene.max_objects, 0, 200));
  TANDEM_RETURN_IF_ERROR(scene.Get("object_min_size_m", &o->scene.object_min_size_m, 0.01, 3.0));
  TANDEM_RETURN_IF_ERROR(scene.Get("object_max_size_m", &o->scene.object_max_size_m, 0.01, 3.0));
  TANDEM_RETURN_IF_ERROR(scene.Get("min_lights", &o->scene.min_lights, 1, 8));
  TANDEM_RETURN_IF_ERROR(scene.Get("max_lights", &o->scene.max_lights, 1, 8));
  TANDEM_RETURN_IF_ERROR(scene.Get("curved_segments", &o->scene.curved_segments, 8, 512));
  TANDEM_RETURN_IF_ERROR(scene.Get("room_cell_m", &o->scene.room_cell_m, 0.05, 100.0));
  TANDEM_RETURN_IF_ERROR(scene.Get("path_clearance_m", &o->scene.path_clearance_m, 0.0, 2.0));

  ConfigReader trajectory = cfg.Section("trajectory");
  TANDEM_RETURN_IF_ERROR(trajectory.Get("num_frames", &o->trajectory.num_frames, 1, 1000000));
  TANDEM_RETURN_IF_ERROR(trajectory.Get("fps", &o->trajectory.fps, 1e-3, 1000.0));
  TANDEM_RETURN_IF_ERROR(trajectory.Get("speed_mps", &o->trajectory.speed_mps, 0.01, 5.0));
  TANDEM_RETURN_IF_ERROR(trajectory.Get("speed_scale", &o->trajectory.speed_scale, 1e-3, 10.0));
  TANDEM_RETURN_IF_ERROR(trajectory.Get("max_roll_deg", &o->trajectory.max_roll_deg, 0.0, 45.0));
  TANDEM_RETURN_IF_ERROR(trajectory.Get("clearance_m", &o->trajectory.clearance_m, 0.0, 1.0));

  ConfigReader render = cfg.Section("render");
  TANDEM_RETURN_IF_ERROR(render.Get("num_threads", &o->render.num_threads, 0, 256));
  TANDEM_RETURN_IF_ERROR(render.Get("near_plane_m", &o->render.near_plane_m, 1e-4, 1.0));

  // The photometric section is read (and checked) even for the clean preset.
  ConfigReader photometric = cfg.Section("photometric");
  PhotometricOptions& p = o->photometric;
  TANDEM_RETURN_IF_ERROR(photometric.Get("exposure_log_amplitude", &p.exposure_log_amplitude, 0.0, 3.0));
  TANDEM_RETURN_IF_ERROR(photometric.Get("exposure_period_s", &p.exposure_period_s, 0.1, 1e4));
  TANDEM_RETURN_IF_ERROR(photometric.Get("exposure_step_probability", &p.exposure_step_probability, 0.0, 1.0));
  TANDEM_RETURN_IF_ERROR(photometric.Get("exposure_step_max_log", &p.exposure_step_max_log, 0.0, 3.0));
  TANDEM_RETURN_IF_ERROR(photometric.Get("vignetting_strength", &p.vignetting_strength, 0.0, 1.0));
  TANDEM_RETURN_IF_ERROR(photometric.Get("gamma", &p.gamma, 0.2, 5.0));
  TANDEM_RETURN_IF_ERROR(photometric.Get("noise_sigma", &p.noise_sigma, 0.0, 100.0));
  TANDEM_RETURN_IF_ERROR(photometric.Get("motion_blur_samples", &p.motion_blur_samples, 1, 64));
  TANDEM_RETURN_IF_ERROR(photometric.Get("shutter_fraction", &p.shutter_fraction, 0.0, 1.0));
  return cfg.Finish();
}

bool ParseInt(const std::string& text, long long min, long long max, long long* value) {
  if (text.empty()) return false;
  char* end = nullptr;
  errno = 0;
  const long long v = std::strtoll(text.c_str(), &end, 10);
  if (errno != 0 || *end != '\0' || v < min || v > max) return false;
  *value = v;
  return true;
}

int Fail(const std::string& message) {
  std::fprintf(stderr, "tandem_render_sequence: error: %s\n", message.c_str());
  return 1;
}

}  // namespace

int main(int argc, char** argv) {
  std::map<std::string, std::string> flags;
  const std::vector<std::string> known = {"--out", "--seed", "--frames", "--config", "--width", "--height", "--preset",
                                          "--threads"};
  for (int i = 1; i < argc; ++i) {
    const std::string flag = argv[i];
    if (flag == "--help" || flag == "-h") {
      std::fputs(kUsage, stdout);
      return 0;
    }
    bool is_known = false;
    for (const std::string& k : known) is_known |= flag == k;
    if (!is_known) {
      std::fprintf(stderr, "tandem_render_sequence: error: unknown flag '%s'\n%s", flag.c_str(), kUsage);
      return 2;
    }
    if (i + 1 >= argc) {
      std::fprintf(stderr, "tandem_render_sequence: error: %s needs a value\n%s", flag.c_str(), kUsage);
      return 2;
    }
    flags[flag] = argv[++i];
  }
  if (!flags.count("--out") || flags["--out"].empty()) {
    std::fprintf(stderr, "tandem_render_sequence: error: --out DIR is required\n%s", kUsage);
    return 2;
  }

  SequenceOptions options;
  std::string preset = "clean";
  if (flags.count("--config")) {
    const Status s = ReadConfig(flags["--config"], &options, &preset);
    if (!s.ok()) return Fail(s.ToString());
  }
  long long value = 0;
  uint64_t seed = 0;
  if (flags.count("--seed")) {
    if (!ParseInt(flags["--seed"], 0, (1LL << 62), &value)) return Fail("bad value for --seed: '" + flags["--seed"] + "'");
    seed = uint64_t(value);
  }
  if (flags.count("--frames")) {
    if (!ParseInt(flags["--frames"], 1, 1000000, &value)) return Fail("bad value for --frames: '" + flags["--frames"] + "'");
    options.trajectory.num_frames = int(value);
  }
  if (flags.count("--threads")) {
    if (!ParseInt(flags["--threads"], 0, 256, &value)) return Fail("bad value for --threads: '" + flags["--threads"] + "'");
    options.render.num_threads = int(value);
  }
  if (flags.count("--width") != flags.count("--height")) return Fail("--width and --height go together");
  if (flags.count("--width")) {
    long long w = 0, h = 0;
    if (!ParseInt(flags["--width"], 8, 16384, &w)) return Fail("bad value for --width: '" + flags["--width"] + "'");
    if (!ParseInt(flags["--height"], 8, 16384, &h)) return Fail("bad value for --height: '" + flags["--height"] + "'");
    options.camera = options.camera.Resized(int(w), int(h));
  }
  if (flags.count("--preset")) preset = flags["--preset"];
  if (preset == "clean") {
    options.photometric = PhotometricOptions{};
  } else if (preset != "photometric") {
    return Fail("bad value for --preset: '" + preset + "' (clean or photometric)");
  } else if (!flags.count("--config")) {
    options.photometric = PhotometricPreset();
  }
  options.preset = preset;

  const std::string dir = flags["--out"];
  std::printf("tandem_render_sequence: %d frames %dx%d, seed %llu, preset %s -> %s\n", options.trajectory.num_frames,
              options.camera.width, options.camera.height, static_cast<unsigned long long>(seed), preset.c_str(),
              dir.c_str());
  const Status s = WriteSequence(dir, options, seed, [](int done, int total) {
    std::printf("\rframe %d/%d", done, total);
    if (done == total) std::printf("\n");
    std::fflush(stdout);
  });
  if (!s.ok()) return Fail(s.ToString());
  std::printf("done: %s\n", dir.c_str());
  return 0;
}
