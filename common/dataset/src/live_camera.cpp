#include "tandem/dataset/live_camera.h"

#include <opencv2/imgproc.hpp>
#include <opencv2/videoio.hpp>

#include <atomic>
#include <chrono>
#include <condition_variable>
#include <cstring>
#include <mutex>
#include <thread>

namespace tandem {

struct LiveCamera::Impl {
  LiveCameraOptions options;
  cv::VideoCapture capture;
  std::optional<Rectifier> rectifier;
  PinholeCamera camera;
  std::thread grabber;
  std::mutex mutex;
  std::condition_variable changed;
  cv::Mat latest;            // newest raw frame not yet delivered
  double latest_time = 0.0;  // seconds since the stream was opened
  bool has_new = false;
  bool ended = false;
  std::atomic<bool> stop{false};
  size_t dropped = 0;
  size_t delivered = 0;
  std::chrono::steady_clock::time_point start = std::chrono::steady_clock::now();

  double period_s = 0.0;  // grabber pacing (playback_fps), 0 = none

  void Run() {
    cv::Mat frame;
    auto due = std::chrono::steady_clock::now();
    while (!stop) {
      if (period_s > 0) {
        std::this_thread::sleep_until(due);
        due += std::chrono::duration_cast<std::chrono::steady_clock::duration>(std::chrono::duration<double>(period_s));
      }
      if (!capture.read(frame) || frame.empty()) break;
      const double t = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
      std::unique_lock<std::mutex> lock(mutex);
      if (options.keep_all_frames) {
        changed.wait(lock, [&] { return !has_new || stop; });
      } else if (has_new) {
        ++dropped;
      }
      frame.copyTo(latest);
      latest_time = t;
      has_new = true;
      changed.notify_all();
    }
    std::lock_guard<std::mutex> lock(mutex);
    ended = true;
    changed.notify_all();
  }
};

LiveCamera::LiveCamera(std::unique_ptr<Impl> impl) : impl_(std::move(impl)) {}

LiveCamera::~LiveCamera() {
  impl_->stop = true;
  impl_->changed.notify_all();
  if (impl_->grabber.joinable()) impl_->grabber.join();
}

StatusOr<std::unique_ptr<LiveCamera>> LiveCamera::Open(const LiveCameraOptions& options) {
  auto impl = std::make_unique<Impl>();
  impl->options = options;
  const bool is_index = !options.source.empty() && options.source.find_first_not_of("0123456789") == std::string::npos;
  const bool opened = is_index ? impl->capture.open(std::stoi(options.source)) : impl->capture.open(options.source);
  if (!opened || !impl->capture.isOpened()) {
    return NotFound("cannot open camera/stream '" + options.source + "' with OpenCV VideoCapture");
  }
  const int w = static_cast<int>(impl->capture.get(cv::CAP_PROP_FRAME_WIDTH));
  const int h = static_cast<int>(impl->capture.get(cv::CAP_PROP_FRAME_HEIGHT));
  if (w <= 0 || h <= 0) return DataLoss("stream '" + options.source + "' reports no frame size");
  if (options.calibration) {
    if (options.calibration->pinhole.width != w || options.calibration->pinhole.height != h) {
      return InvalidArgument("calibration is for " + std::to_string(options.calibration->pinhole.width) + "x" +
                             std::to_string(options.calibration->pinhole.height) + " but '" + options.source +
                             "' delivers " + std::to_string(w) + "x" + std::to_string(h));
    }
    TANDEM_ASSIGN_OR_RETURN(Rectifier r, Rectifier::Create(*options.calibration, options.width > 0 ? options.width : w,
                                                           options.height > 0 ? options.height : h));
    impl->camera = r.target();
    impl->rectifier = std::move(r);
  } else {
    impl->camera = {0.8 * w, 0.8 * w, (w - 1) / 2.0, (h - 1) / 2.0, w, h};
  }
  double fps = options.playback_fps;
  if (fps < 0) fps = impl->capture.get(cv::CAP_PROP_FPS);
  impl->period_s = fps > 0 ? 1.0 / fps : 0.0;
  Impl* raw = impl.get();
  impl->grabber = std::thread([raw] { raw->Run(); });
  return std::unique_ptr<LiveCamera>(new LiveCamera(std::move(impl)));
}

const PinholeCamera& LiveCamera::camera() const { return impl_->camera; }

size_t LiveCamera::dropped_frames() const {
  std::lock_guard<std::mutex> lock(impl_->mutex);
  return impl_->dropped;
}

StatusOr<bool> LiveCamera::Next(Frame* frame) {
  cv::Mat bgr;
  double t;
  {
    std::unique_lock<std::mutex> lock(impl_->mutex);
    impl_->changed.wait(lock, [&] { return impl_->has_new || impl_->ended; });
    if (!impl_->has_new) return false;
    bgr = impl_->latest.clone();
    t = impl_->latest_time;
    impl_->has_new = false;
    impl_->changed.notify_all();
  }
  cv::Mat rgb;
  if (bgr.channels() == 1) {
    cv::cvtColor(bgr, rgb, cv::COLOR_GRAY2RGB);
  } else {
    cv::cvtColor(bgr, rgb, cv::COLOR_BGR2RGB);
  }
  ImageRgb img(rgb.cols, rgb.rows);
  for (int y = 0; y < rgb.rows; ++y) std::memcpy(img.row(y), rgb.ptr(y), size_t(rgb.cols) * 3);
  Frame f;
  f.index = impl_->delivered++;
  f.timestamp = t;
  f.rgb = impl_->rectifier ? impl_->rectifier->Apply(img) : std::move(img);
  f.gray = ToGray(f.rgb);
  *frame = std::move(f);
  return true;
}

}  // namespace tandem
