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

namespace {

// `depth` without the pixels within `radius` of a depth discontinuity (a
// neighbour more than `rel_step` nearer or farther, or without depth): the
// image there mixes two surfaces and the depth belongs to one of them.
DepthMap WithoutDepthEdges(const DepthMap& depth, int radius, float rel_step) {
  const int w = depth.width(), h = depth.height();
  DepthMap lo(w, h, 0.0f), hi(w, h, 0.0f), lo2(w, h, 0.0f), hi2(w, h, 0.0f);
  auto value = [&](int x, int y) { const float d = depth(x, y); return IsValidDepth(d) ? d : 0.0f; };
  for (int y = 0; y < h; ++y)
    for (int x = 0; x < w; ++x) {
      float a = value(x, y), b = a;
      for (int k = std::max(0, x - radius); k <= std::min(w - 1, x + radius); ++k) {
        a = std::min(a, value(k, y));
        b = std::max(b, value(k, y));
      }
      lo(x, y) = a;
      hi(x, y) = b;
    }
  DepthMap out(w, h, 0.0f);
  for (int y = 0; y < h; ++y)
    for (int x = 0; x < w; ++x) {
      const float d = value(x, y);
      if (d <= 0 || x < radius || y < radius || x + radius >= w || y + radius >= h) continue;
      float a = lo(x, y), b = hi(x, y);
      for (int k = y - radius; k <= y + radius; ++k) {
        a = std::min(a, lo(x, k));
        b = std::max(b, hi(x, k));
      }
      if (a >= (1.0f - rel_step) * d && b <= (1.0f + rel_step) * d) out(x, y) = d;
    }
  return out;
}

}  // namespace

DepthBuffer MakeDepthBuffer(int width, int height, const std::vector<SparseDepthPoint>& sparse, const DepthMap& dense_in,
                            DepthMode mode) {
  const bool use_dense = mode != DepthMode::kSparse && dense_in.width() == width && dense_in.height() == height;
  const DepthMap dense = use_dense ? WithoutDepthEdges(dense_in, kDenseEdgeRadiusPx, kDenseEdgeRelStep) : DepthMap();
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
    // Dilation into empty 3x3 neighbours (mean inverse depth of the filled
    // ones). A dilated value is only a guess from a neighbour, so where a
    // dense depth exists (combined mode) the dense value wins there; the
    // point's own pixel always keeps the sparse value.
    DepthMap dilated = buf.depth;
    for (int y = 1; y + 1 < height; ++y) {
      for (int x = 1; x + 1 < width; ++x) {
        if (buf.is_sparse(x, y)) continue;
        if (use_dense && IsValidDepth(dense(x, y))) continue;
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
  if (use_dense) {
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
  if (!(max_abs_log_alpha > 0)) return InvalidArgument("tracker.max_abs_log_alpha must be > 0");
  if (!(max_abs_beta > 0)) return InvalidArgument("tracker.max_abs_beta must be > 0");
  if (!(retrack_factor >= 1.0)) return InvalidArgument("tracker.retrack_factor must be >= 1");
  if (!(affine_prior_weight >= 0)) return InvalidArgument("tracker.affine_prior_weight must be >= 0");
  return Status::Ok();
}

namespace {

// At most `cap` of the candidate pixels `idx` (row-major indices into a w x
// h image, squared gradients `g2`), spread over the image: cells of about
// w * h / cap pixels give up their strongest pixel in turn (all cells'
// first, the strongest of those first, then all cells' second, ...).
// Returned in row-major order.
std::vector<int> ThinByGradient(const std::vector<int>& idx, const std::vector<float>& g2, int w, int h, size_t cap) {
  if (idx.size() <= cap) return idx;
  const int cell = std::max(1, int(std::sqrt(double(w) * h / double(cap))));
  const int gw = (w + cell - 1) / cell, gh = (h + cell - 1) / cell;
  std::vector<int> start(size_t(gw) * gh + 1, 0);
  auto cell_of = [&](int i) { return (i / w) / cell * gw + (i % w) / cell; };
  for (int i : idx) ++start[size_t(cell_of(i)) + 1];
  for (size_t c = 1; c < start.size(); ++c) start[c] += start[c - 1];
  std::vector<int> order(idx.size());
  {
    std::vector<int> fill(start.begin(), start.end() - 1);
    for (size_t k = 0; k < idx.size(); ++k) order[size_t(fill[size_t(cell_of(idx[k]))]++)] = int(k);
  }
  for (size_t c = 0; c + 1 < start.size(); ++c)
    std::sort(order.begin() + start[c], order.begin() + start[c + 1], [&](int a, int b) {
      return g2[size_t(a)] > g2[size_t(b)] || (g2[size_t(a)] == g2[size_t(b)] && a < b);
    });
  std::vector<int> out;
  out.reserve(cap);
  std::vector<int> round;
  for (int r = 0; out.size() < cap; ++r) {
    round.clear();
    for (size_t c = 0; c + 1 < start.size(); ++c)
      if (start[c] + r < start[c + 1]) round.push_back(order[size_t(start[c] + r)]);
    if (round.empty()) break;
    const size_t room = cap - out.size();
    if (round.size() > room) {
      std::nth_element(round.begin(), round.begin() + long(room), round.end(), [&](int a, int b) {
        return g2[size_t(a)] > g2[size_t(b)] || (g2[size_t(a)] == g2[size_t(b)] && a < b);
      });
      round.resize(room);
    }
    for (int k : round) out.push_back(idx[size_t(k)]);
  }
  std::sort(out.begin(), out.end());
  return out;
}

}  // namespace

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
          // Sparse children (isolated points) are averaged; a pixel of
          // dense depth only with all four children, so that the margin
          // around depth edges and holes grows with the pixel size.
          float s = 0, n = 0, s_sp = 0, n_sp = 0;
          for (int k = 0; k < 4; ++k) {
            const int xx = 2 * x + (k & 1), yy = 2 * y + (k >> 1);
            if (idepth(xx, yy) > 0) {
              s += idepth(xx, yy);
              n += 1;
              if (sparse(xx, yy)) {
                s_sp += idepth(xx, yy);
                n_sp += 1;
              }
            }
          }
          if (n_sp > 0) {
            id2(x, y) = s_sp / n_sp;
            sp2(x, y) = 1;
          } else if (n == 4) {
            id2(x, y) = s / n;
          }
        }
      idepth = std::move(id2);
      sparse = std::move(sp2);
    }
    const ImageF& img = kf.image[l];
    const PinholeCamera& cam = kf.camera[l];
    const int w = img.width(), h = img.height();
    // Candidates: every pixel with depth, whatever its source, whose
    // gradient reaches min_dense_gradient; over the cap they are thinned
    // spatially (cells of about w * h / cap pixels, the strongest gradient
    // of each cell first, then the second strongest, ...).
    const float g2min = float(options.min_dense_gradient * options.min_dense_gradient);
    std::vector<int> cand;
    std::vector<float> cand_g2;
    for (int y = 2; y < h - 2; ++y)
      for (int x = 2; x < w - 2; ++x) {
        if (!(idepth(x, y) > 0)) continue;
        const float gx = kf.gx[l](x, y), gy = kf.gy[l](x, y);
        const float g2 = gx * gx + gy * gy;
        if (g2 < g2min) continue;
        cand.push_back(y * w + x);
        cand_g2.push_back(g2);
      }
    std::vector<int> chosen = ThinByGradient(cand, cand_g2, w, h, size_t(options.max_points_per_level));
    size_t num_sparse = 0;
    for (int idx : chosen) num_sparse += sparse.data()[idx] ? 1 : 0;
    if (l == 0) {
      ref.num_sparse_level0_ = num_sparse;
      ref.num_dense_level0_ = chosen.size() - num_sparse;
    }
    auto& pts = ref.points_[l];
    pts.reserve(chosen.size());
    for (int idx : chosen) {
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
    // A brightness transfer far from any exposure change (DSO: |log a| >
    // 1.2 or |b| > 200) is divergence: alpha -> 0 flattens the image and
    // the pose loses its gradient, yet most residuals stay inliers.
    if (opt.estimate_affine && (std::abs(la) > opt.max_abs_log_alpha || std::abs(beta) > opt.max_abs_beta)) {
      res.ok = false;
      res.rmse = std::max(res.level_rmse[level], opt.outlier_threshold);
      res.T_frame_ref = T;
      res.transfer = {std::exp(la), beta};
      return res;
    }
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
