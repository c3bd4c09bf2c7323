#include "tandem/render/sequence.h"

#include <cstdio>
#include <filesystem>
#include <sstream>
#include <system_error>

#include "tandem/common/io.h"
#include "tandem/common/mesh.h"

namespace tandem::render {
namespace {

std::string Num(double v) {
  char buffer[32];
  std::snprintf(buffer, sizeof(buffer), "%.10g", v);
  return buffer;
}

std::string Vec(const Eigen::Vector3d& v) { return "[" + Num(v.x()) + ", " + Num(v.y()) + ", " + Num(v.z()) + "]"; }

std::string FrameName(int index) {
  char buffer[16];
  std::snprintf(buffer, sizeof(buffer), "%06d.png", index);
  return buffer;
}

std::string Timestamp(int index, double fps) {
  char buffer[32];
  std::snprintf(buffer, sizeof(buffer), "%.6f", index / fps);
  return buffer;
}

}  // namespace

Status SequenceOptions::Validate() const {
  TANDEM_RETURN_IF_ERROR(camera.Validate());
  TANDEM_RETURN_IF_ERROR(scene.Validate());
  TANDEM_RETURN_IF_ERROR(trajectory.Validate());
  TANDEM_RETURN_IF_ERROR(render.Validate());
  TANDEM_RETURN_IF_ERROR(photometric.Validate());
  if (preset.empty()) return InvalidArgument("SequenceOptions.preset: must not be empty");
  return Status::Ok();
}

std::string SequenceYaml(const SequenceOptions& o, uint64_t seed) {
  std::ostringstream s;
  s << "# Synthetic sequence written by tandem_render (layout: see tandem/render/sequence.h)\n"
    << "format: tandem-synthetic\n"
    << "version: 1\n"
    << "seed: " << seed << "\n"
    << "width: " << o.camera.width << "\n"
    << "height: " << o.camera.height << "\n"
    << "fx: " << Num(o.camera.fx) << "\n"
    << "fy: " << Num(o.camera.fy) << "\n"
    << "cx: " << Num(o.camera.cx) << "\n"
    << "cy: " << Num(o.camera.cy) << "\n"
    << "depth_scale: " << Num(kDepthPngScale) << "\n"
    << "fps: " << Num(o.trajectory.fps) << "\n"
    << "num_frames: " << o.trajectory.num_frames << "\n"
    << "render:\n"
    << "  preset: " << o.preset << "\n"
    << "  scene:\n"
    << "    room_min_size_m: " << Vec(o.scene.room_min_size_m) << "\n"
    << "    room_max_size_m: " << Vec(o.scene.room_max_size_m) << "\n"
    << "    min_objects: " << o.scene.min_objects << "\n"
    << "    max_objects: " << o.scene.max_objects << "\n"
    << "    object_min_size_m: " << Num(o.scene.object_min_size_m) << "\n"
    << "    object_max_size_m: " << Num(o.scene.object_max_size_m) << "\n"
    << "    min_lights: " << o.scene.min_lights << "\n"
    << "    max_lights: " << o.scene.max_lights << "\n"
    << "    curved_segments: " << o.scene.curved_segments << "\n"
    << "    room_cell_m: " << Num(o.scene.room_cell_m) << "\n"
    << "    path_clearance_m: " << Num(o.scene.path_clearance_m) << "\n"
    << "  trajectory:\n"
    << "    speed_mps: " << Num(o.trajectory.speed_mps) << "\n"
    << "    speed_scale: " << Num(o.trajectory.speed_scale) << "\n"
    << "    max_roll_deg: " << Num(o.trajectory.max_roll_deg) << "\n"
    << "    clearance_m: " << Num(o.trajectory.clearance_m) << "\n"
    << "  near_plane_m: " << Num(o.render.near_plane_m) << "\n"
    << "  photometric:\n"
    << "    exposure_log_amplitude: " << Num(o.photometric.exposure_log_amplitude) << "\n"
    << "    exposure_period_s: " << Num(o.photometric.exposure_period_s) << "\n"
    << "    exposure_step_probability: " << Num(o.photometric.exposure_step_probability) << "\n"
    << "    exposure_step_max_log: " << Num(o.photometric.exposure_step_max_log) << "\n"
    << "    vignetting_strength: " << Num(o.photometric.vignetting_strength) << "\n"
    << "    gamma: " << Num(o.photometric.gamma) << "\n"
    << "    noise_sigma: " << Num(o.photometric.noise_sigma) << "\n"
    << "    motion_blur_samples: " << o.photometric.motion_blur_samples << "\n"
    << "    shutter_fraction: " << Num(o.photometric.shutter_fraction) << "\n";
  return s.str();
}

Status WriteSequence(const std::string& dir, const SequenceOptions& options, uint64_t seed,
                     const ProgressCallback& progress) {
  TANDEM_RETURN_IF_ERROR(options.Validate());
  namespace fs = std::filesystem;
  for (const char* sub : {"rgb", "depth"}) {
    std::error_code error;
    fs::create_directories(fs::path(dir) / sub, error);
    if (error) return InvalidArgument("WriteSequence: cannot create " + (fs::path(dir) / sub).string() + ": " + error.message());
  }
  // Written first so an unwritable directory fails before any rendering.
  TANDEM_RETURN_IF_ERROR(WriteFile(dir + "/sequence.yaml", SequenceYaml(options, seed)));

  TANDEM_ASSIGN_OR_RETURN(const Scene scene, GenerateScene(options.scene, seed));
  TANDEM_ASSIGN_OR_RETURN(const std::vector<SE3> poses, GenerateTrajectory(scene, options.trajectory, seed));
  const int n = options.trajectory.num_frames;
  const double fps = options.trajectory.fps;
  const std::vector<double> gains = GenerateExposureGains(options.photometric, n, fps, seed);
  const Renderer renderer(scene, options.camera, options.render);

  std::ostringstream rgb_list, depth_list, exposure_list;
  rgb_list << "# timestamp filename (tandem-synthetic, seed " << seed << ")\n";
  depth_list << "# timestamp filename; 16-bit PNG, depth_m = value / " << Num(kDepthPngScale) << "\n";
  exposure_list << "# timestamp exposure_gain\n";
  for (int i = 0; i < n; ++i) {
    const PhotometricParams params = FrameParams(options.photometric, gains[size_t(i)], seed, i);
    const RenderedFrame frame = options.photometric.HasMotionBlur()
                                    ? renderer.RenderBlurred(poses[size_t(i)], ShutterPoses(poses, i, options.photometric), params)
                                    : renderer.Render(poses[size_t(i)], params);
    const std::string name = FrameName(i), stamp = Timestamp(i, fps);
    TANDEM_RETURN_IF_ERROR(WritePng(dir + "/rgb/" + name, frame.rgb));
    TANDEM_RETURN_IF_ERROR(WriteDepthPng(dir + "/depth/" + name, frame.depth, kDepthPngScale));
    rgb_list << stamp << " rgb/" << name << "\n";
    depth_list << stamp << " depth/" << name << "\n";
    exposure_list << stamp << " " << Num(gains[size_t(i)]) << "\n";
    if (progress) progress(i + 1, n);
  }
  TANDEM_RETURN_IF_ERROR(WriteFile(dir + "/rgb.txt", rgb_list.str()));
  TANDEM_RETURN_IF_ERROR(WriteFile(dir + "/depth.txt", depth_list.str()));
  TANDEM_RETURN_IF_ERROR(WriteFile(dir + "/exposure.txt", exposure_list.str()));
  TANDEM_RETURN_IF_ERROR(WriteTumTrajectory(dir + "/groundtruth.txt", ToStamped(poses, fps)));
  TANDEM_RETURN_IF_ERROR(WritePly(dir + "/mesh.ply", scene.mesh()));
  return Status::Ok();
}

}  // namespace tandem::render
