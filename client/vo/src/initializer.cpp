#include "tandem/vo/initializer.h"

#include <algorithm>

#include <opencv2/calib3d.hpp>
#include <opencv2/core.hpp>
#include <opencv2/core/eigen.hpp>
#include <opencv2/imgproc.hpp>
#include <opencv2/video/tracking.hpp>

namespace tandem::vo {

Status InitializerOptions::Validate() const {
  if (num_features < 50) return InvalidArgument("initializer.num_features must be >= 50");
  if (!(min_parallax_px > 0)) return InvalidArgument("initializer.min_parallax_px must be > 0");
  if (max_frames < 2) return InvalidArgument("initializer.max_frames must be >= 2");
  if (!(min_inlier_ratio > 0 && min_inlier_ratio <= 1)) return InvalidArgument("initializer.min_inlier_ratio must lie in (0, 1]");
  if (min_points < 8) return InvalidArgument("initializer.min_points must be >= 8");
  return Status::Ok();
}

namespace {
cv::Mat ToMat(const ImageF& img) {
  cv::Mat m(img.height(), img.width(), CV_8UC1);
  for (int y = 0; y < img.height(); ++y)
    for (int x = 0; x < img.width(); ++x) m.at<uint8_t>(y, x) = cv::saturate_cast<uint8_t>(img(x, y));
  return m;
}
}  // namespace

struct Initializer::Impl {
  PinholeCamera camera;
  InitializerOptions options;
  cv::Mat K;
  std::vector<cv::Mat> first_pyr, last_pyr;
  std::vector<cv::Point2f> first_pts, cur_pts;
  std::vector<uint8_t> alive;
  std::vector<std::vector<cv::Point2f>> history;  // corners in each frame tried, in order
};

Initializer::Initializer(const PinholeCamera& camera, const InitializerOptions& options) : impl_(new Impl) {
  impl_->camera = camera;
  impl_->options = options;
  impl_->K = (cv::Mat_<double>(3, 3) << camera.fx, 0, camera.cx, 0, camera.fy, camera.cy, 0, 0, 1);
}
Initializer::~Initializer() = default;

void Initializer::Reset(const ImageF& first) {
  Impl& s = *impl_;
  const cv::Mat m = ToMat(first);
  cv::goodFeaturesToTrack(m, s.first_pts, s.options.num_features, 0.005, 10);
  cv::buildOpticalFlowPyramid(m, s.first_pyr, cv::Size(21, 21), 3);
  s.last_pyr = s.first_pyr;
  s.cur_pts = s.first_pts;
  s.alive.assign(s.first_pts.size(), 1);
  s.history.clear();
  frames_tried_ = 0;
}

Initializer::State Initializer::AddFrame(const ImageF& frame, InitializerResult* result, std::string* message) {
  Impl& s = *impl_;
  ++frames_tried_;
  if (s.first_pts.size() < size_t(s.options.min_points)) {
    *message = "too few corners in the first frame (" + std::to_string(s.first_pts.size()) + ")";
    return State::kFailed;
  }
  std::vector<cv::Mat> pyr;
  cv::buildOpticalFlowPyramid(ToMat(frame), pyr, cv::Size(21, 21), 3);
  std::vector<cv::Point2f> next;
  std::vector<uint8_t> ok;
  std::vector<float> err;
  cv::calcOpticalFlowPyrLK(s.last_pyr, pyr, s.cur_pts, next, ok, err, cv::Size(21, 21), 3);
  s.last_pyr = pyr;
  int n_alive = 0;
  for (size_t i = 0; i < next.size(); ++i) {
    s.alive[i] = s.alive[i] && ok[i] && next[i].x >= 0 && next[i].y >= 0 && next[i].x < s.camera.width &&
                 next[i].y < s.camera.height;
    n_alive += s.alive[i];
  }
  s.cur_pts = next;
  s.history.push_back(next);
  if (n_alive < s.options.min_points) {
    *message = "lost the initialisation corners (" + std::to_string(n_alive) + " left)";
    return State::kFailed;
  }
  std::vector<cv::Point2f> p0, p1;
  std::vector<size_t> original;
  for (size_t i = 0; i < next.size(); ++i)
    if (s.alive[i]) {
      p0.push_back(s.first_pts[i]);
      p1.push_back(next[i]);
      original.push_back(i);
    }
  std::vector<double> flow;
  for (size_t i = 0; i < p0.size(); ++i) flow.push_back(cv::norm(p1[i] - p0[i]));
  std::nth_element(flow.begin(), flow.begin() + flow.size() / 2, flow.end());
  if (flow[flow.size() / 2] < s.options.min_parallax_px) {
    if (frames_tried_ >= s.options.max_frames) {
      *message = "motion too small: median flow " + std::to_string(flow[flow.size() / 2]) + " px after " +
                 std::to_string(frames_tried_) + " frames";
      return State::kFailed;
    }
    return State::kCollecting;
  }
  cv::Mat inl;
  const cv::Mat E = cv::findEssentialMat(p0, p1, s.K, cv::RANSAC, 0.999, 1.0, inl);
  if (E.rows != 3 || E.cols != 3) {
    *message = "no essential matrix";
    return frames_tried_ >= s.options.max_frames ? State::kFailed : State::kCollecting;
  }
  // recoverPose overwrites the mask with the points that pass the cheirality check.
  const cv::Mat inl_ransac = inl.clone();
  cv::Mat R, t, tri;
  // Points up to 1000 baselines away count (OpenCV's usual 50 rejects most
  // of a room seen over the few centimetres of an initialisation baseline).
  const int good = cv::recoverPose(E, p0, p1, s.K, R, t, 1000.0, inl, tri);
  Eigen::Matrix3d Re;
  Eigen::Vector3d te;
  cv::cv2eigen(R, Re);
  cv::cv2eigen(t, te);
  // Parallax after removing the rotation: pure rotation leaves none.
  const Eigen::Matrix3d K = s.camera.K(), H = K * Re * K.inverse();
  std::vector<double> derot;
  for (size_t i = 0; i < p0.size(); ++i) {
    if (!inl.at<uint8_t>(int(i))) continue;
    const Eigen::Vector3d q = H * Eigen::Vector3d(p0[i].x, p0[i].y, 1.0);
    derot.push_back(std::hypot(q.x() / q.z() - p1[i].x, q.y() / q.z() - p1[i].y));
  }
  if (derot.size() < size_t(s.options.min_points) || good < s.options.min_points ||
      double(good) < s.options.min_inlier_ratio * cv::countNonZero(inl_ransac)) {
    *message = "two-view geometry unreliable (" + std::to_string(good) + " of " + std::to_string(p0.size()) +
               " corners consistent)";
    return frames_tried_ >= s.options.max_frames ? State::kFailed : State::kCollecting;
  }
  std::nth_element(derot.begin(), derot.begin() + derot.size() / 2, derot.end());
  if (derot[derot.size() / 2] < 0.5 * s.options.min_parallax_px) {
    *message = "motion is mostly rotational (de-rotated median flow " + std::to_string(derot[derot.size() / 2]) +
               " px); waiting for translation";
    return frames_tried_ >= s.options.max_frames ? State::kFailed : State::kCollecting;
  }
  result->points.clear();
  result->T_intermediate_first.clear();
  std::vector<float> depths;
  std::vector<size_t> point_corner;  // corner index of each point
  for (int i = 0; i < tri.cols; ++i) {
    if (!inl.at<uint8_t>(i)) continue;
    const double w = tri.at<double>(3, i);
    if (std::abs(w) < 1e-12) continue;
    const double z = tri.at<double>(2, i) / w;
    if (z <= 0 || z > 1000.0) continue;
    result->points.push_back({p0[i].x, p0[i].y, float(z)});
    depths.push_back(float(z));
    point_corner.push_back(original[size_t(i)]);
  }
  if (depths.size() < size_t(s.options.min_points)) {
    *message = "too few triangulated points (" + std::to_string(depths.size()) + ")";
    return frames_tried_ >= s.options.max_frames ? State::kFailed : State::kCollecting;
  }
  std::nth_element(depths.begin(), depths.begin() + depths.size() / 2, depths.end());
  const double scale = 1.0 / depths[depths.size() / 2];
  for (auto& p : result->points) p.depth *= float(scale);
  result->T_cur_first = SE3(Re, te * scale);
  // The frames in between: PnP of their corners against the points, from
  // the pose interpolated between the first and the current frame.
  std::vector<cv::Point3f> X;
  for (const auto& p : result->points)
    X.emplace_back(float((p.u - s.camera.cx) / s.camera.fx * p.depth), float((p.v - s.camera.cy) / s.camera.fy * p.depth),
                   p.depth);
  const size_t n_between = s.history.empty() ? 0 : s.history.size() - 1;
  for (size_t k = 0; k < n_between; ++k) {
    std::vector<cv::Point2f> uv;
    for (size_t i : point_corner) uv.push_back(s.history[k][i]);
    const double f = double(k + 1) / double(n_between + 1);
    const SE3 guess = SE3::Exp(f * result->T_cur_first.Log());
    cv::Mat rvec, tvec, Rg;
    cv::eigen2cv(Eigen::Matrix3d(guess.rotation()), Rg);
    cv::Rodrigues(Rg, rvec);
    cv::eigen2cv(Eigen::Vector3d(guess.translation()), tvec);
    SE3 T = guess;
    if (X.size() >= 6 && cv::solvePnP(X, uv, s.K, cv::noArray(), rvec, tvec, true, cv::SOLVEPNP_ITERATIVE)) {
      cv::Mat Rm;
      cv::Rodrigues(rvec, Rm);
      Eigen::Matrix3d Rk;
      Eigen::Vector3d tk;
      cv::cv2eigen(Rm, Rk);
      cv::cv2eigen(tvec, tk);
      if (Rk.allFinite() && tk.allFinite()) T = SE3(Eigen::Quaterniond(Rk).normalized(), tk);
    }
    result->T_intermediate_first.push_back(T);
  }
  return State::kSucceeded;
}

}  // namespace tandem::vo
