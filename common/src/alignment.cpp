#include "tandem/common/alignment.h"

#include <Eigen/SVD>
#include <cmath>
#include <string>

namespace tandem {

StatusOr<Sim3> UmeyamaAlignment(const std::vector<Vec3>& src, const std::vector<Vec3>& dst, bool with_scale) {
  if (src.size() != dst.size()) {
    return InvalidArgument("UmeyamaAlignment: " + std::to_string(src.size()) + " source points but " +
                           std::to_string(dst.size()) + " destination points");
  }
  const size_t n = src.size();
  if (n < 3) {
    return InvalidArgument("UmeyamaAlignment: needs at least 3 correspondences, got " + std::to_string(n));
  }
  for (size_t i = 0; i < n; ++i) {
    if (!src[i].allFinite() || !dst[i].allFinite()) {
      return InvalidArgument("UmeyamaAlignment: correspondence " + std::to_string(i) + " is not finite");
    }
  }

  Vec3 mean_src = Vec3::Zero(), mean_dst = Vec3::Zero();
  for (size_t i = 0; i < n; ++i) {
    mean_src += src[i];
    mean_dst += dst[i];
  }
  mean_src /= double(n);
  mean_dst /= double(n);

  // Covariance and source variance with the 1/n normalisation of the paper.
  Mat3 cov = Mat3::Zero();
  double var_src = 0.0;
  for (size_t i = 0; i < n; ++i) {
    const Vec3 a = src[i] - mean_src;
    const Vec3 b = dst[i] - mean_dst;
    cov += b * a.transpose();
    var_src += a.squaredNorm();
  }
  cov /= double(n);
  var_src /= double(n);

  Eigen::JacobiSVD<Mat3> svd(cov, Eigen::ComputeFullU | Eigen::ComputeFullV);
  const Vec3 d = svd.singularValues();
  // Rank < 2 (all points on a line or at one place, in either set) leaves the
  // rotation about that line undetermined.
  if (!(d(0) > 0.0) || d(1) <= 1e-10 * d(0) || var_src <= 0.0) {
    return InvalidArgument("UmeyamaAlignment: degenerate point sets (coincident or collinear points, " +
                           std::to_string(n) + " correspondences)");
  }
  Mat3 S = Mat3::Identity();
  if (svd.matrixU().determinant() * svd.matrixV().determinant() < 0.0) S(2, 2) = -1.0;
  const Mat3 R = svd.matrixU() * S * svd.matrixV().transpose();
  const double scale = with_scale ? (d.asDiagonal() * S).trace() / var_src : 1.0;
  if (!(scale > 0.0) || !std::isfinite(scale)) {
    return InvalidArgument("UmeyamaAlignment: degenerate point sets (scale " + std::to_string(scale) + ")");
  }
  const Vec3 t = mean_dst - scale * R * mean_src;
  return Sim3(scale, SE3(R, t));
}

}  // namespace tandem
