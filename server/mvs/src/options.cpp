#include <cmath>
#include <string>

#include "tandem/mvs/cva_mvsnet.h"
#include "tandem/mvs/mvs_options.h"

namespace tandem::mvs {

const char* MvsPrecisionName(MvsPrecision precision) {
  switch (precision) {
    case MvsPrecision::kFloat32: return "fp32";
    case MvsPrecision::kFloat16: return "fp16";
  }
  return "?";
}

Status MvsOptions::Validate() const {
  for (int s = 0; s < kNumStages; ++s) {
    const std::string stage = "[" + std::to_string(s) + "]";
    const int d = planes_per_stage[size_t(s)];
    if (!(d == 4 || (d >= 8 && d % 8 == 0))) {
      return InvalidArgument("planes_per_stage" + stage + " = " + std::to_string(d) +
                             ": must be 4 or a positive multiple of 8");
    }
    const double r = interval_ratios[size_t(s)];
    if (!std::isfinite(r) || r <= 0.0) {
      return InvalidArgument("interval_ratios" + stage + " = " + std::to_string(r) + ": must be positive");
    }
  }
  if (interval_ratios[0] != 1.0) {
    return InvalidArgument("interval_ratios[0] = " + std::to_string(interval_ratios[0]) +
                           ": must be 1 (the later ratios are relative to stage 1's interval)");
  }
  if (num_views < 2) {
    return InvalidArgument("num_views = " + std::to_string(num_views) + ": needs at least 2 (a reference and a source)");
  }
  if (!std::isfinite(discard_percentage) || discard_percentage < 0.0 || discard_percentage >= 100.0) {
    return InvalidArgument("discard_percentage = " + std::to_string(discard_percentage) + ": must be in [0, 100)");
  }
  if (device.empty()) return InvalidArgument("device is empty (use cpu, cuda or cuda:N)");
  if (precision == MvsPrecision::kFloat16 && device.rfind("cuda", 0) != 0) {
    return InvalidArgument("precision = fp16 needs a CUDA device, but device is '" + device + "'");
  }
  return Status::Ok();
}

namespace {

Status ValidatePose(const SE3& T, size_t i) {
  const Eigen::Matrix4d M = T.matrix();
  if (!M.allFinite()) return InvalidArgument("T_world_cam[" + std::to_string(i) + "] is not finite");
  const Eigen::Matrix3d R = T.rotation();
  if (!((R.transpose() * R - Eigen::Matrix3d::Identity()).cwiseAbs().maxCoeff() < 1e-6) ||
      !(std::abs(R.determinant() - 1.0) < 1e-6)) {
    return InvalidArgument("T_world_cam[" + std::to_string(i) + "] has no proper rotation");
  }
  return Status::Ok();
}

}  // namespace

Status ValidateWindow(const MvsWindow& w, const MvsOptions& options) {
  const size_t n = w.T_world_cam.size();
  if (n < 2) return InvalidArgument("the window has " + std::to_string(n) + " views; at least 2 are needed");
  if (int(n) != options.num_views) {
    return InvalidArgument("the window has " + std::to_string(n) + " poses but options.num_views is " +
                           std::to_string(options.num_views));
  }
  if (!w.images.empty() && w.images.size() != n) {
    return InvalidArgument("the window has " + std::to_string(w.images.size()) + " images but " + std::to_string(n) +
                           " poses");
  }
  const int ref = w.ResolvedReference();
  if (ref < 0 || ref >= int(n)) {
    return InvalidArgument("reference_index " + std::to_string(w.reference_index) + " is outside the window of " +
                           std::to_string(n) + " views");
  }
  TANDEM_RETURN_IF_ERROR(w.camera.Validate());
  if (w.camera.width % kImageSizeMultiple != 0 || w.camera.height % kImageSizeMultiple != 0) {
    return InvalidArgument("image size " + std::to_string(w.camera.width) + "x" + std::to_string(w.camera.height) +
                           " is not divisible by " + std::to_string(kImageSizeMultiple) + " (resize or crop, e.g. " +
                           std::to_string(w.camera.width / kImageSizeMultiple * kImageSizeMultiple) + "x" +
                           std::to_string(w.camera.height / kImageSizeMultiple * kImageSizeMultiple) + ")");
  }
  const Eigen::Vector4d k(w.camera.fx, w.camera.fy, w.camera.cx, w.camera.cy);
  if (!k.allFinite()) return InvalidArgument("camera intrinsics are not finite");
  for (size_t i = 0; i < w.images.size(); ++i) {
    if (w.images[i].width() != w.camera.width || w.images[i].height() != w.camera.height) {
      return InvalidArgument("image " + std::to_string(i) + " is " + std::to_string(w.images[i].width()) + "x" +
                             std::to_string(w.images[i].height()) + " but the camera is " +
                             std::to_string(w.camera.width) + "x" + std::to_string(w.camera.height));
    }
  }
  for (size_t i = 0; i < n; ++i) TANDEM_RETURN_IF_ERROR(ValidatePose(w.T_world_cam[i], i));
  if (!std::isfinite(w.depth_min_m) || !std::isfinite(w.depth_max_m) || w.depth_min_m <= 0.0 ||
      w.depth_max_m <= w.depth_min_m) {
    return InvalidArgument("depth range [" + std::to_string(w.depth_min_m) + ", " + std::to_string(w.depth_max_m) +
                           "] m: needs 0 < depth_min_m < depth_max_m");
  }
  return Status::Ok();
}

}  // namespace tandem::mvs
