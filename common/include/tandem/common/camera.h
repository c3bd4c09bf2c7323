// Camera models: pinhole intrinsics, radial-tangential and equidistant
// (fisheye) distortion, and rectification of distorted images to a pinhole
// target of a chosen size.
//
// Pixel convention: the centre of the top-left pixel is (0, 0), so the image
// spans [-0.5, w - 0.5] x [-0.5, h - 0.5]. Scaling an image by s maps pixel
// u to (u + 0.5) s - 0.5, so fx' = s fx and cx' = (cx + 0.5) s - 0.5.
#pragma once

#include <string>
#include <vector>

#include <Eigen/Core>

#include "tandem/common/image.h"
#include "tandem/common/status.h"

namespace tandem {

/// Pinhole intrinsics K = [fx 0 cx; 0 fy cy; 0 0 1] for an image of
/// width x height pixels.
struct PinholeCamera {
  double fx = 0, fy = 0, cx = 0, cy = 0;
  int width = 0, height = 0;

  Eigen::Matrix3d K() const;
  /// Pixel of a point in the camera frame (z > 0 is in front).
  Eigen::Vector2d Project(const Eigen::Vector3d& p_cam) const {
    return {fx * p_cam.x() / p_cam.z() + cx, fy * p_cam.y() / p_cam.z() + cy};
  }
  /// Point at depth z (along the optical axis) seen at pixel (u, v).
  Eigen::Vector3d Unproject(double u, double v, double z) const {
    return {(u - cx) / fx * z, (v - cy) / fy * z, z};
  }
  /// Intrinsics of the same camera at another image size.
  PinholeCamera Resized(int new_width, int new_height) const;
  /// Pyramid level `level` (image halved `level` times, sizes floored).
  PinholeCamera AtLevel(int level) const;
  /// Positive focal lengths and sizes; the error names the bad field.
  Status Validate() const;
};

enum class DistortionModel { kNone, kRadTan, kEquidistant };
const char* DistortionModelName(DistortionModel model);

/// A pinhole camera with lens distortion acting on normalised coordinates.
///  - kRadTan (OpenCV/Kalibr "radial-tangential"): k1, k2, p1, p2[, k3].
///  - kEquidistant (Kannala-Brandt / OpenCV fisheye): k1, k2, k3, k4.
struct DistortedCamera {
  PinholeCamera pinhole;
  DistortionModel model = DistortionModel::kNone;
  std::vector<double> coeffs;

  Status Validate() const;
  /// Normalised undistorted (x, y) -> normalised distorted.
  Eigen::Vector2d Distort(const Eigen::Vector2d& xy) const;
  /// Inverse of Distort by Gauss-Newton; converges to 1e-12 in normalised
  /// units within the lens' valid field of view.
  Eigen::Vector2d Undistort(const Eigen::Vector2d& xy_distorted) const;
  /// Raw pixel of a camera-frame point / undistorted normalised ray of a
  /// raw pixel (z = 1).
  Eigen::Vector2d ProjectToPixel(const Eigen::Vector3d& p_cam) const;
  Eigen::Vector3d PixelToRay(double u, double v) const;
};

/// How the pinhole target of a rectification is chosen.
enum class RectifyPolicy {
  kCrop,   // the largest view whose every pixel has valid input (DSO "crop")
  kKeepK,  // the raw camera's K, rescaled to the target size
};

/// Maps raw distorted images to an undistorted pinhole image of a chosen
/// size. Built once per camera; applying it is a bilinear remap.
class Rectifier {
 public:
  static StatusOr<Rectifier> Create(const DistortedCamera& raw, int target_width, int target_height,
                                    RectifyPolicy policy = RectifyPolicy::kCrop);

  const PinholeCamera& target() const { return target_; }
  const DistortedCamera& raw() const { return raw_; }

  /// Input must be raw-sized; pixels that map outside the input are 0.
  ImageF Apply(const ImageF& raw_image) const;
  ImageRgb Apply(const ImageRgb& raw_image) const;
  /// Raw pixel sampled by target pixel (x, y).
  Eigen::Vector2f SourcePixel(int x, int y) const { return map_[size_t(y) * target_.width + x]; }

 private:
  DistortedCamera raw_;
  PinholeCamera target_;
  std::vector<Eigen::Vector2f> map_;  // per target pixel: raw pixel
};

}  // namespace tandem
