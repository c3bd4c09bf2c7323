#include "tandem/common/camera.h"

#include <algorithm>
#include <cmath>

#include <Eigen/LU>

namespace tandem {

Eigen::Matrix3d PinholeCamera::K() const {
  Eigen::Matrix3d K;
  K << fx, 0, cx, 0, fy, cy, 0, 0, 1;
  return K;
}

PinholeCamera PinholeCamera::Resized(int new_width, int new_height) const {
  const double sx = double(new_width) / width, sy = double(new_height) / height;
  PinholeCamera c;
  c.fx = fx * sx;
  c.fy = fy * sy;
  c.cx = (cx + 0.5) * sx - 0.5;
  c.cy = (cy + 0.5) * sy - 0.5;
  c.width = new_width;
  c.height = new_height;
  return c;
}

PinholeCamera PinholeCamera::AtLevel(int level) const {
  // A pyramid halves the scale exactly even when a size is odd (and floored).
  PinholeCamera c = *this;
  for (int i = 0; i < level; ++i) {
    c.width /= 2;
    c.height /= 2;
  }
  const double s = std::ldexp(1.0, -level);
  c.fx = fx * s;
  c.fy = fy * s;
  c.cx = (cx + 0.5) * s - 0.5;
  c.cy = (cy + 0.5) * s - 0.5;
  return c;
}

Status PinholeCamera::Validate() const {
  if (!(std::isfinite(fx) && fx != 0)) return InvalidArgument("camera fx must be finite and non-zero");
  if (!(std::isfinite(fy) && fy != 0)) return InvalidArgument("camera fy must be finite and non-zero");
  if (!std::isfinite(cx) || !std::isfinite(cy)) return InvalidArgument("camera cx/cy must be finite");
  if (width <= 0 || height <= 0) {
    return InvalidArgument("camera image size must be positive, got " + std::to_string(width) + "x" +
                           std::to_string(height));
  }
  return Status::Ok();
}

const char* DistortionModelName(DistortionModel model) {
  switch (model) {
    case DistortionModel::kNone: return "none";
    case DistortionModel::kRadTan: return "radial-tangential";
    case DistortionModel::kEquidistant: return "equidistant";
  }
  return "unknown";
}

Status DistortedCamera::Validate() const {
  TANDEM_RETURN_IF_ERROR(pinhole.Validate());
  switch (model) {
    case DistortionModel::kNone:
      if (!coeffs.empty()) return InvalidArgument("distortion model 'none' takes no coefficients");
      break;
    case DistortionModel::kRadTan:
      if (coeffs.size() != 4 && coeffs.size() != 5) {
        return InvalidArgument("radial-tangential distortion needs 4 or 5 coefficients (k1 k2 p1 p2 [k3]), got " +
                               std::to_string(coeffs.size()));
      }
      break;
    case DistortionModel::kEquidistant:
      if (coeffs.size() != 4) {
        return InvalidArgument("equidistant distortion needs 4 coefficients (k1 k2 k3 k4), got " +
                               std::to_string(coeffs.size()));
      }
      break;
  }
  for (double c : coeffs) {
    if (!std::isfinite(c)) return InvalidArgument("distortion coefficients must be finite");
  }
  return Status::Ok();
}

Eigen::Vector2d DistortedCamera::Distort(const Eigen::Vector2d& xy) const {
  const double x = xy.x(), y = xy.y();
  switch (model) {
    case DistortionModel::kNone: return xy;
    case DistortionModel::kRadTan: {
      const double k1 = coeffs[0], k2 = coeffs[1], p1 = coeffs[2], p2 = coeffs[3];
      const double k3 = coeffs.size() > 4 ? coeffs[4] : 0.0;
      const double r2 = x * x + y * y;
      const double radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
      return {x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x),
              y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y};
    }
    case DistortionModel::kEquidistant: {
      const double r = std::sqrt(x * x + y * y);
      if (r < 1e-12) return xy;
      const double theta = std::atan(r);
      const double t2 = theta * theta;
      const double theta_d =
          theta * (1.0 + t2 * (coeffs[0] + t2 * (coeffs[1] + t2 * (coeffs[2] + t2 * coeffs[3]))));
      return xy * (theta_d / r);
    }
  }
  return xy;
}

Eigen::Vector2d DistortedCamera::Undistort(const Eigen::Vector2d& xy_distorted) const {
  if (model == DistortionModel::kNone) return xy_distorted;
  if (model == DistortionModel::kEquidistant) {
    // Radially symmetric: solve theta_d(theta) = |xy_d| by Newton, then
    // r = tan(theta). Rays at or beyond 90 degrees have no z = 1 point.
    const double rd = xy_distorted.norm();
    if (rd < 1e-12) return xy_distorted;
    double theta = rd;
    for (int it = 0; it < 20; ++it) {
      const double t2 = theta * theta;
      const double f = theta * (1 + t2 * (coeffs[0] + t2 * (coeffs[1] + t2 * (coeffs[2] + t2 * coeffs[3])))) - rd;
      const double df = 1 + t2 * (3 * coeffs[0] + t2 * (5 * coeffs[1] + t2 * (7 * coeffs[2] + t2 * 9 * coeffs[3])));
      const double step = f / df;
      theta -= step;
      if (std::abs(step) < 1e-15) break;
    }
    theta = std::min(theta, M_PI / 2 - 1e-6);
    return xy_distorted * (std::tan(theta) / rd);
  }
  Eigen::Vector2d xy = xy_distorted;
  const double h = 1e-7;
  for (int it = 0; it < 30; ++it) {
    const Eigen::Vector2d r = Distort(xy) - xy_distorted;
    if (r.squaredNorm() < 1e-26) break;
    Eigen::Matrix2d J;
    J.col(0) = (Distort(xy + Eigen::Vector2d(h, 0)) - Distort(xy - Eigen::Vector2d(h, 0))) / (2 * h);
    J.col(1) = (Distort(xy + Eigen::Vector2d(0, h)) - Distort(xy - Eigen::Vector2d(0, h))) / (2 * h);
    xy -= J.inverse() * r;
  }
  return xy;
}

Eigen::Vector2d DistortedCamera::ProjectToPixel(const Eigen::Vector3d& p_cam) const {
  const Eigen::Vector2d d = Distort({p_cam.x() / p_cam.z(), p_cam.y() / p_cam.z()});
  return {pinhole.fx * d.x() + pinhole.cx, pinhole.fy * d.y() + pinhole.cy};
}

Eigen::Vector3d DistortedCamera::PixelToRay(double u, double v) const {
  const Eigen::Vector2d n = Undistort({(u - pinhole.cx) / pinhole.fx, (v - pinhole.cy) / pinhole.fy});
  return {n.x(), n.y(), 1.0};
}

namespace {

// Target intrinsics mapping the image [-0.5, w-0.5] onto the normalised
// rectangle [x0, x1] x [y0, y1].
PinholeCamera PinholeForRect(double x0, double x1, double y0, double y1, int w, int h) {
  PinholeCamera c;
  c.width = w;
  c.height = h;
  c.fx = w / (x1 - x0);
  c.fy = h / (y1 - y0);
  c.cx = -0.5 - c.fx * x0;
  c.cy = -0.5 - c.fy * y0;
  return c;
}

}  // namespace

StatusOr<Rectifier> Rectifier::Create(const DistortedCamera& raw, int target_width, int target_height,
                                      RectifyPolicy policy) {
  TANDEM_RETURN_IF_ERROR(raw.Validate());
  if (target_width <= 1 || target_height <= 1) {
    return InvalidArgument("rectification target size must be at least 2x2, got " + std::to_string(target_width) +
                           "x" + std::to_string(target_height));
  }
  Rectifier r;
  r.raw_ = raw;
  const PinholeCamera& K = raw.pinhole;
  const double W = K.width, H = K.height;
  auto normalised = [&](double u, double v) {
    return raw.Undistort({(u - K.cx) / K.fx, (v - K.cy) / K.fy});
  };
  auto fits = [&](const PinholeCamera& target) {
    // Every target pixel must sample inside the raw image (bilinear support).
    for (int y = 0; y < target.height; ++y) {
      for (int x = 0; x < target.width; ++x) {
        if (y != 0 && y != target.height - 1 && x != 0 && x != target.width - 1 && (y % 8) != 0) continue;
        const Eigen::Vector2d p = raw.ProjectToPixel(target.Unproject(x, y, 1.0));
        if (!(p.x() >= 0 && p.y() >= 0 && p.x() <= W - 1 && p.y() <= H - 1)) return false;
      }
    }
    return true;
  };

  if (policy == RectifyPolicy::kKeepK) {
    r.target_ = K.Resized(target_width, target_height);
  } else {
    // Inscribed rectangle of the undistorted image outline, in normalised
    // coordinates: the innermost point of each border.
    double x0 = -1e9, x1 = 1e9, y0 = -1e9, y1 = 1e9;
    const int n = 200;
    for (int i = 0; i <= n; ++i) {
      const double u = (W - 1) * i / n, v = (H - 1) * i / n;
      x0 = std::max(x0, normalised(0, v).x());
      x1 = std::min(x1, normalised(W - 1, v).x());
      y0 = std::max(y0, normalised(u, 0).y());
      y1 = std::min(y1, normalised(u, H - 1).y());
    }
    if (!(x1 > x0 && y1 > y0)) return InvalidArgument("camera distortion leaves no valid undistorted area");
    PinholeCamera target = PinholeForRect(x0, x1, y0, y1, target_width, target_height);
    // Shrink until every pixel has input (the outline need not be convex).
    for (int attempt = 0; attempt < 100 && !fits(target); ++attempt) {
      const double cxn = 0.5 * (x0 + x1), cyn = 0.5 * (y0 + y1), s = 0.995;
      x0 = cxn + (x0 - cxn) * s;
      x1 = cxn + (x1 - cxn) * s;
      y0 = cyn + (y0 - cyn) * s;
      y1 = cyn + (y1 - cyn) * s;
      target = PinholeForRect(x0, x1, y0, y1, target_width, target_height);
    }
    if (!fits(target)) return Internal("could not find a valid crop for this camera's distortion");
    r.target_ = target;
  }
  r.map_.resize(size_t(target_width) * target_height);
  for (int y = 0; y < target_height; ++y) {
    for (int x = 0; x < target_width; ++x) {
      const Eigen::Vector2d p = raw.ProjectToPixel(r.target_.Unproject(x, y, 1.0));
      r.map_[size_t(y) * target_width + x] = p.cast<float>();
    }
  }
  return r;
}

ImageF Rectifier::Apply(const ImageF& raw_image) const {
  ImageF out(target_.width, target_.height, 0.0f);
  const float maxx = raw_image.width() - 1, maxy = raw_image.height() - 1;
  for (int y = 0; y < target_.height; ++y) {
    for (int x = 0; x < target_.width; ++x) {
      const Eigen::Vector2f& p = map_[size_t(y) * target_.width + x];
      if (p.x() >= 0 && p.y() >= 0 && p.x() <= maxx && p.y() <= maxy) out(x, y) = SampleBilinear(raw_image, p.x(), p.y());
    }
  }
  return out;
}

ImageRgb Rectifier::Apply(const ImageRgb& raw_image) const {
  ImageRgb out(target_.width, target_.height);
  const int W = raw_image.width(), H = raw_image.height();
  for (int y = 0; y < target_.height; ++y) {
    for (int x = 0; x < target_.width; ++x) {
      const Eigen::Vector2f& p = map_[size_t(y) * target_.width + x];
      if (!(p.x() >= 0 && p.y() >= 0 && p.x() <= W - 1 && p.y() <= H - 1)) continue;
      const int x0 = std::min(int(p.x()), W - 2), y0 = std::min(int(p.y()), H - 2);
      const float ax = p.x() - x0, ay = p.y() - y0;
      const Rgb8 &a = raw_image(x0, y0), &b = raw_image(x0 + 1, y0), &c = raw_image(x0, y0 + 1),
                 &d = raw_image(x0 + 1, y0 + 1);
      auto mix = [&](uint8_t va, uint8_t vb, uint8_t vc, uint8_t vd) {
        const float v = (1 - ay) * ((1 - ax) * va + ax * vb) + ay * ((1 - ax) * vc + ax * vd);
        return static_cast<uint8_t>(std::clamp(v + 0.5f, 0.0f, 255.0f));
      };
      out(x, y) = {mix(a.r, b.r, c.r, d.r), mix(a.g, b.g, c.g, d.g), mix(a.b, b.b, c.b, d.b)};
    }
  }
  return out;
}

}  // namespace tandem
