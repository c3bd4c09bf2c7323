#include "tandem/vo/photometric.h"

#include <fstream>
#include <sstream>

#include "tandem/common/io.h"

namespace tandem::vo {

AffineTransfer TransferFromTo(const AffineLight& host, double exposure_host, const AffineLight& target,
                              double exposure_target) {
  double ratio = 1.0;
  if (exposure_host > 0.0 && exposure_target > 0.0) ratio = exposure_target / exposure_host;
  AffineTransfer t;
  t.alpha = std::exp(target.a - host.a) * ratio;
  t.beta = target.b - t.alpha * host.b;
  return t;
}

StatusOr<PhotometricCalibration> PhotometricCalibration::FromGammaAndCos4(double gamma, double vignette_strength,
                                                                          int width, int height, double focal_px,
                                                                          double cx, double cy) {
  if (!(gamma >= 0.2 && gamma <= 5.0)) return InvalidArgument("photometric.gamma must lie in [0.2, 5]");
  if (!(vignette_strength >= 0.0 && vignette_strength < 1.0))
    return InvalidArgument("photometric.vignette_strength must lie in [0, 1)");
  if (width <= 0 || height <= 0 || !(focal_px > 0.0)) return InvalidArgument("photometric: bad camera size/focal");
  PhotometricCalibration c;
  if (gamma != 1.0) {
    c.has_response_ = true;
    for (int i = 0; i < 256; ++i) c.inverse_response_[i] = float(255.0 * std::pow(i / 255.0, gamma));
  }
  if (vignette_strength > 0.0) {
    c.vignette_ = ImageF(width, height);
    for (int y = 0; y < height; ++y) {
      for (int x = 0; x < width; ++x) {
        const double r2 = ((x - cx) * (x - cx) + (y - cy) * (y - cy)) / (focal_px * focal_px);
        const double cos2 = 1.0 / (1.0 + r2);
        c.vignette_(x, y) = float(1.0 - vignette_strength * (1.0 - cos2 * cos2));
      }
    }
  }
  return c;
}

StatusOr<PhotometricCalibration> PhotometricCalibration::FromFiles(const std::string& response_path,
                                                                   const std::string& vignette_path) {
  PhotometricCalibration c;
  if (!response_path.empty()) {
    TANDEM_ASSIGN_OR_RETURN(std::string text, ReadFile(response_path));
    std::istringstream in(text);
    for (int i = 0; i < 256; ++i) {
      double v;
      if (!(in >> v)) return DataLoss(response_path + ": expected 256 inverse-response values, got " + std::to_string(i));
      c.inverse_response_[i] = float(v);
    }
    c.has_response_ = true;
  }
  if (!vignette_path.empty()) {
    auto v16 = ReadPng16(vignette_path);
    if (v16.ok()) {
      c.vignette_ = ImageF(v16->width(), v16->height());
      float vmax = 1.0f;
      for (uint16_t p : v16->pixels()) vmax = std::max(vmax, float(p));
      for (size_t i = 0; i < v16->size(); ++i) c.vignette_.data()[i] = v16->data()[i] / vmax;
    } else {
      TANDEM_ASSIGN_OR_RETURN(ImageU8 v8, ReadPngGray(vignette_path));
      c.vignette_ = ToFloat(v8);
      float vmax = 1.0f;
      for (float p : c.vignette_.pixels()) vmax = std::max(vmax, p);
      for (float& p : c.vignette_.pixels()) p /= vmax;
    }
  }
  return c;
}

Status PhotometricCalibration::FitVignetteTo(const PinholeCamera& output, const Rectifier* rectifier) {
  if (vignette_.empty()) return Status::Ok();
  if (vignette_.width() == output.width && vignette_.height() == output.height) return Status::Ok();
  auto size = [](int w, int h) { return std::to_string(w) + "x" + std::to_string(h); };
  if (rectifier && rectifier->target().width == output.width && rectifier->target().height == output.height &&
      vignette_.width() == rectifier->raw().pinhole.width && vignette_.height() == rectifier->raw().pinhole.height) {
    // Outside the sensor the remap gives 0: no vignetting there (those
    // pixels are 0 in the images too).
    ImageF remapped = rectifier->Apply(vignette_);
    for (float& v : remapped.pixels()) {
      if (!(v > 0.0f)) v = 1.0f;
    }
    vignette_ = std::move(remapped);
    return Status::Ok();
  }
  std::string msg = "photometric vignette is " + size(vignette_.width(), vignette_.height()) +
                    " but the VO's images are " + size(output.width, output.height);
  if (rectifier) {
    msg += " (rectified from the sensor's " + size(rectifier->raw().pinhole.width, rectifier->raw().pinhole.height) +
           ")";
  }
  return InvalidArgument(msg + ": give a vignette of the sensor's or the images' size");
}

ImageF PhotometricCalibration::Apply(const ImageF& image) const {
  if (!enabled()) return image;
  const bool vig = !vignette_.empty() && vignette_.width() == image.width() && vignette_.height() == image.height();
  ImageF out(image.width(), image.height());
  for (size_t i = 0; i < image.size(); ++i) {
    float v = image.data()[i];
    if (has_response_) {
      // Linear interpolation of the 256-entry table.
      const float x = std::clamp(v, 0.0f, 255.0f);
      const int i0 = std::min(254, int(x));
      const float f = x - i0;
      v = (1 - f) * inverse_response_[i0] + f * inverse_response_[i0 + 1];
    }
    if (vig) v /= std::max(0.05f, vignette_.data()[i]);
    out.data()[i] = v;
  }
  return out;
}

}  // namespace tandem::vo
