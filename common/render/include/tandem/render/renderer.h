// Rasterising renderer for generated scenes.
//
// For each pixel the nearest triangle is found with a z-buffer (fixed-point
// edge functions with a top-left fill rule, so meshes are watertight); depth
// is the exact intersection of the pixel's ray with that triangle's plane,
// the colour is the surface's solid texture at that world point times
// view-independent Lambertian lighting. The same surface point therefore has
// the same clean colour in every frame.
//
// Image formation, per pixel and channel (linear radiance L of the scene):
//   v = 255 * response(clamp(L * exposure_gain * vignette(r), 0, 1)) + noise
//   response(x) = x^(1 / gamma),  vignette = 1 - s (1 - cos^4(theta)),
// rounded and clamped to 8 bits. All options at their defaults give the
// clean image v = round(255 clamp(L)).
#pragma once

#include <cstdint>
#include <memory>
#include <mutex>
#include <vector>

#include "tandem/common/camera.h"
#include "tandem/common/geometry.h"
#include "tandem/common/image.h"
#include "tandem/common/status.h"
#include "tandem/render/scene.h"

namespace tandem::render {

/// The project's default synthetic camera: 640x480, fx = fy = 420,
/// cx = 319.5, cy = 239.5.
PinholeCamera DefaultCamera();

/// Renderer settings that do not change per frame.
struct RenderOptions {
  int num_threads = 0;        ///< row-band worker threads; 0 = hardware concurrency
  double near_plane_m = 0.05; ///< geometry closer than this (camera z) is clipped
  bool compute_gray = false;  ///< also fill RenderedFrame::gray
  Status Validate() const;
};

/// Per-frame photometric parameters (all defaults = clean image).
struct PhotometricParams {
  double exposure_gain = 1.0;       ///< multiplies linear radiance, > 0
  double vignetting_strength = 0.0; ///< s in [0, 1]: 0 none, 1 full cos^4 falloff
  double gamma = 1.0;               ///< response x^(1/gamma), in [0.2, 5]
  double noise_sigma = 0.0;         ///< Gaussian noise std-dev in 8-bit levels, >= 0
  uint64_t noise_seed = 0;          ///< seed of the noise pattern (use one per frame)
  Status Validate() const;
  bool IsClean() const { return exposure_gain == 1.0 && vignetting_strength == 0.0 && gamma == 1.0 && noise_sigma == 0.0; }
};

/// One rendered view.
struct RenderedFrame {
  ImageRgb rgb;      ///< 8-bit colour image
  DepthMap depth;    ///< z-depth along the optical axis (m); 0 where nothing is hit
  ImageF gray;       ///< luma of rgb in [0, 255] (only with RenderOptions::compute_gray)
};

/// Renders one scene with one camera. Thread-safe: Render may be called
/// concurrently (it only reuses working buffers between calls; results never
/// depend on earlier calls or on the thread count). The scene must outlive
/// the renderer.
class Renderer {
 public:
  ~Renderer();
  Renderer(const Renderer&) = delete;
  Renderer& operator=(const Renderer&) = delete;

  /// Options are assumed valid (check with Validate(); invalid values are
  /// clamped to the nearest valid ones).
  Renderer(const Scene& scene, const PinholeCamera& camera, RenderOptions options = {});

  const PinholeCamera& camera() const { return camera_; }
  const RenderOptions& options() const { return options_; }
  const Scene& scene() const { return scene_; }

  /// Renders the view of a camera at pose T_world_cam (camera -> world;
  /// camera x right, y down, z forward).
  RenderedFrame Render(const SE3& T_world_cam, const PhotometricParams& photometric = {}) const;

  /// Motion blur: averages the linear radiance of views from
  /// `shutter_poses` (e.g. from ShutterPoses()), then applies the
  /// photometric model once. Depth is rendered at T_world_cam (the frame's
  /// ground-truth pose). An empty `shutter_poses` is the same as Render().
  RenderedFrame RenderBlurred(const SE3& T_world_cam, const std::vector<SE3>& shutter_poses,
                              const PhotometricParams& photometric = {}) const;

 private:
  struct Frame;       // working memory of one pass
  struct PassOutput;  // what one pass writes
  void RenderPass(const SE3& T_world_cam, const PassOutput& output, Frame* frame) const;
  void FinishRows(int y0, int y1, const float* radiance, const PhotometricParams& photometric,
                  const std::vector<float>& response_lut, ImageRgb* rgb) const;
  std::unique_ptr<Frame> AcquireFrame() const;
  void ReleaseFrame(std::unique_ptr<Frame> frame) const;
  int NumThreads() const;

  const Scene& scene_;
  PinholeCamera camera_;
  RenderOptions options_;
  // Reused working memory (allocation and page faults cost more than the
  // raster of a small scene); shared between concurrent Render calls.
  mutable std::mutex pool_mutex_;
  mutable std::vector<std::unique_ptr<Frame>> pool_;
};

}  // namespace tandem::render
