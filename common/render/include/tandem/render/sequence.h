// Writing rendered sequences in the project's synthetic layout, which the
// dataset reader depends on exactly:
//
//   DIR/sequence.yaml    format: tandem-synthetic, version: 1, seed, width,
//                        height, fx, fy, cx, cy, depth_scale: 5000, fps,
//                        num_frames, and the options under `render:`
//   DIR/rgb/000000.png   8-bit RGB per frame
//   DIR/depth/000000.png 16-bit, round(depth_m * 5000), 0 = invalid
//   DIR/rgb.txt          "timestamp rgb/000000.png" (timestamp = index / fps)
//   DIR/depth.txt        "timestamp depth/000000.png"
//   DIR/groundtruth.txt  TUM trajectory of T_world_cam
//   DIR/exposure.txt     "timestamp gain" per frame
//   DIR/mesh.ply         ground-truth mesh, world frame, vertex colours
#pragma once

#include <cstdint>
#include <functional>
#include <string>

#include "tandem/common/camera.h"
#include "tandem/common/status.h"
#include "tandem/render/photometric.h"
#include "tandem/render/renderer.h"
#include "tandem/render/scene.h"
#include "tandem/render/trajectory.h"

namespace tandem::render {

constexpr double kDepthPngScale = 5000.0;

/// Everything that defines a sequence besides the seed.
struct SequenceOptions {
  PinholeCamera camera = DefaultCamera();
  SceneOptions scene;
  TrajectoryOptions trajectory;
  RenderOptions render;
  PhotometricOptions photometric;  ///< defaults: clean
  std::string preset = "clean";    ///< name recorded in sequence.yaml
  Status Validate() const;
};

/// Called after each frame is written: (frames done, total).
using ProgressCallback = std::function<void(int, int)>;

/// Generates scene and trajectory from `seed`, renders every frame and
/// writes the layout above into `dir` (created if missing; existing files
/// are overwritten).
Status WriteSequence(const std::string& dir, const SequenceOptions& options, uint64_t seed,
                     const ProgressCallback& progress = nullptr);

/// The sequence.yaml text (exposed for tests).
std::string SequenceYaml(const SequenceOptions& options, uint64_t seed);

}  // namespace tandem::render
