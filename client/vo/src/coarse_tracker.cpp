#include "tandem/vo/coarse_tracker.h"

#include <algorithm>
#include <cmath>

#include <Eigen/Cholesky>

namespace tandem::vo {

const char* DepthModeName(DepthMode mode) {
  switch (mode) {
    case DepthMode::kSparse: return "sparse";
    case DepthMode::kCombined: return "combined";
    case DepthMode::kDense: return "dense";
  }
  return "?";
}

StatusOr<DepthMode> ParseDepthMode(const std::string& name) {
  if (name == "sparse") return DepthMode::kSparse;
  if (name == "combined") return DepthMode::kCombined;
  if (name == "dense") return DepthMode::kDense;
  return InvalidArgument("depth mode '" + name + "' is not one of sparse, combined, dense");
}

DepthBuffer MakeDepthBuffer(int width, int height, const std::vector<SparseDepthPoint>& sparse, const DepthMap& dense,
                            DepthMode mode) {
  DepthBuffer buf;
  buf.depth = DepthMap(width, height, 0.0f);
  buf.is_sparse = ImageU8(width, height, 0);
  if (mode != DepthMode::kDense) {
    // Inverse depths are averaged where points share a pixel.
    ImageF sum(width, height, 0.0f), cnt(width, height, 0.0f);
    for (const SparseDepthPoint& p : sparse) {
      const int x = int(std::lround(p.u)), y = int(std::lround(p.v));
      if (!sum.inside(x, y) || !IsValidDepth(p.depth)) continue;
      sum(x, y) += 1.0f / p.depth;
      cnt(x, y) += 1.0f;
    }
    for (int y = 0; y < height; ++y)
      for (int x = 0; x < width; ++x)
        if (cnt(x, y) > 0) {
          buf.depth(x, y) = cnt(x, y) / sum(x, y);
          buf.is_sparse(x, y) = 1;
        }
    // Dilation into empty 3x3 neighbours (mean inverse depth of the filled ones).
    DepthMap dilated = buf.depth;
    for (int y = 1; y + 1 < height; ++y) {
      for (int x = 1; x + 1 < width; ++x) {
        if (buf.is_sparse(x, y)) continue;
        float s = 0, n = 0;
        for (int dy = -1; dy <= 1; ++dy)
          for (int dx = -1; dx <= 1; ++dx)
            if (buf.is_sparse(x + dx, y + dy)) {
              s += 1.0f / buf.depth(x + dx, y + dy);
              n += 1;
            }
        if (n > 0) dilated(x, y) = n / s;
      }
    }
    for (int y = 0; y < height; ++y)
      for (int x = 0; x < width; ++x)
        if (IsValidDepth(dilated(x, y))) buf.is_sparse(x, y) = 1;
    buf.depth = std::move(dilated);
  }
  if (mode != DepthMode::kSparse && dense.width() == width && dense.height() == height) {
    for (int y = 0; y < height; ++y)
      for (int x = 0; x < width; ++x)
        if (!buf.is_sparse(x, y) && IsValidDepth(dense(x, y))) buf.depth(x, y) = dense(x, y);
  }
  return buf;
}

DepthMap ScaleDepthToSparse(const DepthMap& depth, const std::vector<SparseDepthPoint>& sparse, int min_matches) {
  std::vector<double> ratios;
  for (const SparseDepthPoint& p : sparse) {
    const int x = int(std::lround(p.u)), y = int(std::lround(p.v));
    if (!depth.inside(x, y) || !IsValidDepth(depth(x, y)) || !IsValidDepth(p.depth)) continue;
    ratios.push_back(p.depth / depth(x, y));
  }
  if (int(ratios.size()) < min_matches) return {};
  std::nth_element(ratios.begin(), ratios.begin() + ratios.size() / 2, ratios.end());
  const float s = float(ratios[ratios.size() / 2]);
  DepthMap out = depth;
  for (float& v : out.pixels()) v = IsValidDepth(v) ? v * s : 0.0f;
  return out;
}

Status TrackerOptions::Validate() const {
  if (pyramid_levels < 1 || pyramid_levels > 8) return InvalidArgument("tracker.pyramid_levels must lie in [1, 8]");
  if (max_points_per_level < 50) return InvalidArgument("tracker.max_points_per_level must be >= 50");
  if (!(huber_threshold > 0)) return InvalidArgument("tracker.huber_threshold must be > 0");
  if (!(outlier_threshold > huber_threshold)) return InvalidArgument("tracker.outlier_threshold must exceed huber_threshold");
  if (max_iterations < 1) return InvalidArgument("tracker.max_iterations must be >= 1");
  if (!(retrack_factor >= 1.0)) return InvalidArgument("tracker.retrack_factor must be >= 1");
  if (!(affine_prior_weight >= 0)) return InvalidArgument("tracker.affine_prior_weight must be >= 0");
  return Status::Ok();
}

TrackingReference TrackingReference::Build(const FramePyramid& kf, const DepthBuffer& depth,
                                           const TrackerOptions& options) {
  TrackingReference ref;
  const int levels = std::min(options.pyramid_levels, kf.levels());
  ref.points_.resize(levels);
  ref.cameras_.assign(kf.camera.begin(), kf.camera.begin() + levels);
  // Inverse depth and the sparse flag, halved level by level (valid means only).
  ImageF idepth(depth.depth.width(), depth.depth.height(), 0.0f);
  for (size_t i = 0; i < idepth.size(); ++i) {
    const float d = depth.depth.data()[i];
    idepth.data()[i] = IsValidDepth(d) ? 1.0f / d : 0.0f;
  }
  ImageU8 sparse = depth.is_sparse;
  for (int l = 0; l < levels; ++l) {
    if (l > 0) {
      const int w = idepth.width() / 2, h = idepth.height() / 2;
      ImageF id2(w, h, 0.0f);
      ImageU8 sp2(w, h, 0);
      for (int y = 0; y < h; ++y)
        for (int x = 0; x < w; ++x) {
          float s = 0, n = 0;
          uint8_t sp = 0;
          for (int k = 0; k < 4; ++k) {
            const int xx = 2 * x + (k & 1), yy = 2 * y + (k >> 1);
            if (idepth(xx, yy) > 0) {
              s += idepth(xx, yy);
              n += 1;
              sp |= sparse(xx, yy);
            }
          }
          if (n > 0) id2(x, y) = s / n;
          sp2(x, y) = sp;
        }
      idepth = std::move(id2);
      sparse = std::move(sp2);
    }
    const ImageF& img = kf.image[l];
    const PinholeCamera& cam = kf.camera[l];
    const int w = img.width(), h = img.height();
    const float g2min = float(options.min_dense_gradient * options.min_dense_gradient);
    std::vector<int> sp_idx, dn_idx;
    for (int y = 2; y < h - 2; ++y)
      for (int x = 2; x < w - 2; ++x) {
        if (!(idepth(x, y) > 0)) continue;
        if (sparse(x, y)) {
          sp_idx.push_back(y * w + x);
        } else {
          const float gx = kf.gx[l](x, y), gy = kf.gy[l](x, y);
          if (gx * gx + gy * gy >= g2min) dn_idx.push_back(y * w + x);
        }
      }
    const size_t cap = size_t(options.max_points_per_level);
    auto thin = [](std::vector<int>& v, size_t keep) {
      if (v.size() <= keep) return;
      std::vector<int> out;
      out.reserve(keep);
      const double step = double(v.size()) / double(keep);
      for (size_t i = 0; i < keep; ++i) out.push_back(v[size_t(i * step)]);
      v.swap(out);
    };
    thin(sp_idx, cap);
    thin(dn_idx, cap - sp_idx.size());
    if (l == 0) ref.num_sparse_level0_ = sp_idx.size();
    auto& pts = ref.points_[l];
    pts.reserve(sp_idx.size() + dn_idx.size());
    for (const auto* list : {&sp_idx, &dn_idx})
      for (int idx : *list) {
        const int x = idx % w, y = idx / w;
        pts.push_back({float(x), float(y), float((x - cam.cx) / cam.fx), float((y - cam.cy) / cam.fy), idepth(x, y),
                       img(x, y)});
      }
  }
  return ref;
}

namespace {

using Mat8 = Eigen::Matrix<double, 8, 8>;
using Vec8 = Eigen::Matrix<double, 8, 1>;

struct LevelState {
  double energy = 0;
  int num = 0, inliers = 0;
  Mat8 H = Mat8::Zero();
  Vec8 g = Vec8::Zero();
};

// Energy, and (optionally) the Gauss-Newton system, of one level at (T, log alpha, beta).
LevelState Evaluate(const TrackingReference& ref, const FramePyramid& frame, int level, const SE3& T, double log_alpha,
                    double beta, const TrackerOptions& opt, bool with_system) {
  LevelState st;
  const PinholeCamera& cam = frame.camera[level];
  const ImageF& img = frame.image[level];
  const float fx = float(cam.fx), fy = float(cam.fy), cx = float(cam.cx), cy = float(cam.cy);
  const Eigen::Matrix3f R = T.rotation().cast<float>();
  const Eigen::Vector3f t = T.translation().cast<float>();
  const float alpha = float(std::exp(log_alpha)), b = float(beta);
  const float huber = float(opt.huber_threshold), cutoff = float(opt.outlier_threshold);
  const float wmax = float(img.width() - 3), hmax = float(img.height() - 3);
  // Accumulate in float blocks of a few hundred points, then in double.
  Eigen::Matrix<float, 8, 8> Hf = Eigen::Matrix<float, 8, 8>::Zero();
  Eigen::Matrix<float, 8, 1> gf = Eigen::Matrix<float, 8, 1>::Zero();
  int block = 0;
  for (const TrackingReference::Point& p : ref.points(level)) {
    const Eigen::Vector3f q = R * Eigen::Vector3f(p.rx, p.ry, 1.0f) + t * p.idepth;  // = p' * idepth
    if (q.z() <= 1e-6f) continue;
    const float iz = 1.0f / q.z();
    const float u = fx * q.x() * iz + cx, v = fy * q.y() * iz + cy;
    ++st.num;
    if (!(u > 2 && v > 2 && u < wmax && v < hmax)) {
      st.energy += double(cutoff) * cutoff;
      continue;
    }
    const Sample3 s = SampleWithGradient(frame, level, u, v);
    const float r = s.value - alpha * p.intensity - b;
    const float ar = std::abs(r);
    if (ar > cutoff) {
      st.energy += double(cutoff) * cutoff;
      continue;
    }
    ++st.inliers;
    const float w = ar < huber ? 1.0f : huber / ar;
    st.energy += ar < huber ? double(r) * r : double(huber) * (2 * ar - huber);
    if (!with_system) continue;
    // Point in the frame: X = q / idepth; derivatives w.r.t. a left perturbation of T.
    const float X = q.x() * iz, Y = q.y() * iz;  // normalised coordinates
    const float id = p.idepth * iz;               // 1 / Z
    const float dgx = s.gx * fx, dgy = s.gy * fy;
    Eigen::Matrix<float, 8, 1> J;
    J[0] = id * dgx;
    J[1] = id * dgy;
    J[2] = -id * (X * dgx + Y * dgy);
    J[3] = -X * Y * dgx - (1 + Y * Y) * dgy;
    J[4] = (1 + X * X) * dgx + X * Y * dgy;
    J[5] = -Y * dgx + X * dgy;
    J[6] = opt.estimate_affine ? -alpha * p.intensity : 0.0f;
    J[7] = opt.estimate_affine ? -1.0f : 0.0f;
    // Full 8x8 outer product: fixed-size, vectorised column by column
    // (faster than the triangular rank update).
    const Eigen::Matrix<float, 8, 1> wJ = w * J;
    Hf.noalias() += wJ * J.transpose();
    gf += wJ * r;
    if (++block == 256) {
      st.H += Hf.cast<double>();
      st.g += gf.cast<double>();
      Hf.setZero();
      gf.setZero();
      block = 0;
    }
  }
  st.H += Hf.cast<double>();
  st.g += gf.cast<double>();
  return st;
}

}  // namespace

TrackResult CoarseTracker::Track(const TrackingReference& ref, const FramePyramid& frame, const SE3& T_init,
                                 const AffineTransfer& transfer_init, const std::vector<double>& abort_rmse) const {
  TrackResult res;
  SE3 T = T_init;
  double la = std::log(std::max(1e-6, transfer_init.alpha)), beta = transfer_init.beta;
  const double la0 = la, beta0 = beta;
  const int levels = std::min(ref.levels(), frame.levels());
  res.level_rmse.assign(levels, 0.0);
  const TrackerOptions& opt = options_;
  for (int level = levels - 1; level >= 0; --level) {
    if (ref.points(level).size() < 10) {
      res.ok = false;
      res.rmse = 1e9;
      return res;
    }
    LevelState st = Evaluate(ref, frame, level, T, la, beta, opt, true);
    auto prior = [&](LevelState* s, double la_, double b_) {
      if (opt.affine_prior_weight <= 0 || !opt.estimate_affine) return;
      const double w = opt.affine_prior_weight * s->num;
      s->H(6, 6) += w;
      s->H(7, 7) += w * 1e-2;
      s->g[6] += w * (la_ - la0);
      s->g[7] += w * 1e-2 * (b_ - beta0);
      s->energy += w * ((la_ - la0) * (la_ - la0) + 1e-2 * (b_ - beta0) * (b_ - beta0));
    };
    prior(&st, la, beta);
    double lambda = 0.01;
    for (int it = 0; it < opt.max_iterations; ++it) {
      Mat8 A = st.H;
      for (int i = 0; i < 8; ++i) A(i, i) *= (1.0 + lambda);
      if (!opt.estimate_affine) {
        A.block<2, 8>(6, 0).setZero();
        A.block<8, 2>(0, 6).setZero();
        A(6, 6) = A(7, 7) = 1.0;
      }
      Vec8 rhs = -st.g;
      if (!opt.estimate_affine) rhs.tail<2>().setZero();
      const Vec8 inc = A.ldlt().solve(rhs);
      if (!inc.allFinite()) break;
      const SE3 T_new = SE3::Exp(inc.head<6>()) * T;
      const double la_new = la + inc[6], beta_new = beta + inc[7];
      LevelState nst = Evaluate(ref, frame, level, T_new, la_new, beta_new, opt, true);
      prior(&nst, la_new, beta_new);
      const bool accept = nst.num > 0 && nst.energy / nst.num < st.energy / std::max(1, st.num);
      if (accept) {
        T = T_new;
        la = la_new;
        beta = beta_new;
        st = nst;
        lambda = std::max(1e-4, lambda * 0.5);
      } else {
        lambda *= 4.0;
      }
      if (accept && inc.norm() < opt.convergence_eps) break;
      if (lambda > 1e4) break;
    }
    res.level_rmse[level] = std::sqrt(st.energy / std::max(1, st.num));
    if (level == 0) res.inlier_ratio = double(st.inliers) / std::max(1, st.num);
    if (level < int(abort_rmse.size()) && abort_rmse[level] > 0 && res.level_rmse[level] > abort_rmse[level]) {
      res.ok = false;
      res.rmse = res.level_rmse[level];
      res.T_frame_ref = T;
      return res;
    }
  }
  res.T_frame_ref = T;
  res.transfer = {std::exp(la), beta};
  res.rmse = res.level_rmse[0];
  res.ok = res.inlier_ratio > 0.3 && T.translation().allFinite();
  // Optical flow at level 0 (DSO's keyframe criteria).
  const PinholeCamera& cam = frame.camera[0];
  const Mat3 R = T.rotation();
  const Vec3 t = T.translation();
  double sf = 0, st2 = 0;
  int n = 0;
  for (const TrackingReference::Point& p : ref.points(0)) {
    const Vec3 ray(p.rx, p.ry, 1.0);
    const Vec3 q = R * ray + t * p.idepth, qt = ray + t * p.idepth;
    if (q.z() <= 0 || qt.z() <= 0) continue;
    const double du = cam.fx * q.x() / q.z() + cam.cx - p.x, dv = cam.fy * q.y() / q.z() + cam.cy - p.y;
    const double tu = cam.fx * qt.x() / qt.z() + cam.cx - p.x, tv = cam.fy * qt.y() / qt.z() + cam.cy - p.y;
    sf += du * du + dv * dv;
    st2 += tu * tu + tv * tv;
    ++n;
  }
  res.flow_px = n ? std::sqrt(sf / n) : 0.0;
  res.flow_translation_px = n ? std::sqrt(st2 / n) : 0.0;
  return res;
}

TrackResult CoarseTracker::TrackWithHypotheses(const TrackingReference& ref, const FramePyramid& frame,
                                               const std::vector<SE3>& hypotheses, const AffineTransfer& transfer_init,
                                               double previous_rmse) const {
  TrackResult best;
  best.rmse = 1e18;
  std::vector<double> abort_rmse;
  for (size_t i = 0; i < hypotheses.size(); ++i) {
    TrackResult r = Track(ref, frame, hypotheses[i], transfer_init, abort_rmse);
    r.hypothesis = int(i);
    if (r.ok && (!best.ok || r.rmse < best.rmse)) {
      best = r;
      abort_rmse = r.level_rmse;
      for (double& a : abort_rmse) a *= options_.retrack_factor;
    } else if (!best.ok && r.rmse < best.rmse) {
      best = r;
    }
    if (best.ok && (previous_rmse <= 0 || best.rmse < options_.retrack_factor * previous_rmse)) break;
  }
  return best;
}

std::vector<SE3> MotionHypotheses(const SE3& T_last_ref, const SE3& T_last_prev) {
  std::vector<SE3> h;
  const Vec6 m = T_last_prev.Log();
  h.push_back(T_last_prev * T_last_ref);
  h.push_back(T_last_prev * T_last_prev * T_last_ref);
  h.push_back(SE3::Exp(0.5 * m) * T_last_ref);
  h.push_back(T_last_ref);
  const double rot = 1.5 * M_PI / 180.0;
  for (int axis = 0; axis < 3; ++axis)
    for (double sign : {1.0, -1.0}) {
      Vec6 d = Vec6::Zero();
      d[3 + axis] = sign * rot;
      h.push_back(SE3::Exp(d) * h[0]);
    }
  return h;
}

}  // namespace tandem::vo
