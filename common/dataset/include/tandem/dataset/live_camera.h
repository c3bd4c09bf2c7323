// A live camera (or any stream OpenCV's VideoCapture opens: a device index,
// a video file, a URL) as a FrameSource. A grabber thread keeps only the
// newest frame, so a slow consumer drops frames instead of lagging behind.
#pragma once

#include <memory>
#include <optional>
#include <string>

#include "tandem/dataset/dataset.h"

namespace tandem {

struct LiveCameraOptions {
  /// "0", "1", ... opens a device by index; anything else is a file or URL.
  std::string source = "0";
  /// Calibration of the raw stream. Without one, frames are delivered as
  /// they come with a guessed pinhole (fx = fy = 0.8 * width, centred).
  std::optional<DistortedCamera> calibration;
  /// Output size after rectification (0 = the raw size).
  int width = 0;
  int height = 0;
  /// For files: deliver every frame in order (true) instead of dropping
  /// frames the consumer was too slow for.
  bool keep_all_frames = false;
  /// Pacing of the grabber, for playing a recording as a camera would
  /// deliver it: > 0 at most this many frames per second; < 0 at the rate
  /// the stream reports (OpenCV's CAP_PROP_FPS; 0 or unknown: unpaced);
  /// 0 (default) as fast as the stream delivers (right for devices).
  double playback_fps = 0;
};

class LiveCamera : public FrameSource {
 public:
  static StatusOr<std::unique_ptr<LiveCamera>> Open(const LiveCameraOptions& options);
  ~LiveCamera() override;

  const PinholeCamera& camera() const override;
  /// Blocks until a frame newer than the last one is available; false once
  /// the stream has ended.
  StatusOr<bool> Next(Frame* frame) override;
  /// Frames grabbed but never delivered because a newer one replaced them.
  size_t dropped_frames() const;

 private:
  struct Impl;
  explicit LiveCamera(std::unique_ptr<Impl> impl);
  std::unique_ptr<Impl> impl_;
};

}  // namespace tandem
