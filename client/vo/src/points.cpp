#include "tandem/vo/points.h"

#include <algorithm>
#include <cmath>

namespace tandem::vo {

Status PointSelectorOptions::Validate() const {
  if (target_points < 10) return InvalidArgument("points.target_points must be >= 10");
  if (region_size_px < 8) return InvalidArgument("points.region_size_px must be >= 8");
  if (!(gradient_threshold_add >= 0)) return InvalidArgument("points.gradient_threshold_add must be >= 0");
  if (!(second_pass_factor > 0 && second_pass_factor <= 1)) return InvalidArgument("points.second_pass_factor must lie in (0, 1]");
  return Status::Ok();
}

Status TracerOptions::Validate() const {
  if (!(max_search_px >= 5)) return InvalidArgument("tracer.max_search_px must be >= 5");
  if (!(huber_threshold > 0)) return InvalidArgument("tracer.huber_threshold must be > 0");
  if (!(max_energy > 0)) return InvalidArgument("tracer.max_energy must be > 0");
  if (!(min_quality >= 1)) return InvalidArgument("tracer.min_quality must be >= 1");
  if (!(max_interval_px > 0)) return InvalidArgument("tracer.max_interval_px must be > 0");
  return Status::Ok();
}

std::vector<Eigen::Vector2f> SelectPoints(const FramePyramid& frame, const PointSelectorOptions& opt) {
  const ImageF& gx = frame.gx[0];
  const ImageF& gy = frame.gy[0];
  const int w = gx.width(), h = gx.height();
  ImageF mag(w, h);
  for (size_t i = 0; i < mag.size(); ++i)
    mag.data()[i] = std::sqrt(gx.data()[i] * gx.data()[i] + gy.data()[i] * gy.data()[i]);
  // Region thresholds: median gradient per block + a constant, smoothed over 3x3 blocks.
  const int rs = opt.region_size_px;
  const int bw = (w + rs - 1) / rs, bh = (h + rs - 1) / rs;
  ImageF thr(bw, bh);
  std::vector<int> hist(51);
  for (int by = 0; by < bh; ++by)
    for (int bx = 0; bx < bw; ++bx) {
      std::fill(hist.begin(), hist.end(), 0);
      int n = 0;
      for (int y = by * rs; y < std::min(h, (by + 1) * rs); ++y)
        for (int x = bx * rs; x < std::min(w, (bx + 1) * rs); ++x) {
          ++hist[std::min(50, int(mag(x, y)))];
          ++n;
        }
      int acc = 0, med = 50;
      for (int i = 0; i <= 50; ++i) {
        acc += hist[i];
        if (2 * acc >= n) {
          med = i;
          break;
        }
      }
      thr(bx, by) = float(med + 0.5 + opt.gradient_threshold_add);
    }
  ImageF thr_s(bw, bh);
  for (int by = 0; by < bh; ++by)
    for (int bx = 0; bx < bw; ++bx) {
      float s = 0, n = 0;
      for (int dy = -1; dy <= 1; ++dy)
        for (int dx = -1; dx <= 1; ++dx)
          if (thr.inside(bx + dx, by + dy)) {
            s += thr(bx + dx, by + dy);
            n += 1;
          }
      thr_s(bx, by) = s / n;
    }
  const int border = 5;
  auto select = [&](int cell) {
    std::vector<Eigen::Vector2f> pts;
    const int cw = (w + cell - 1) / cell, ch = (h + cell - 1) / cell;
    std::vector<uint8_t> taken(size_t(cw) * ch, 0);
    for (int cy = 0; cy < ch; ++cy)
      for (int cx = 0; cx < cw; ++cx) {
        float best = 0;
        int bx = -1, by = -1;
        for (int y = std::max(border, cy * cell); y < std::min(h - border, (cy + 1) * cell); ++y)
          for (int x = std::max(border, cx * cell); x < std::min(w - border, (cx + 1) * cell); ++x) {
            const float m = mag(x, y);
            if (m > thr_s(x / rs, y / rs) && m > best) {
              best = m;
              bx = x;
              by = y;
            }
          }
        if (bx >= 0) {
          pts.emplace_back(float(bx), float(by));
          taken[size_t(cy) * cw + cx] = 1;
        }
      }
    // Second pass: 2x2 cells with nothing selected, lower threshold.
    for (int cy = 0; cy < ch; cy += 2)
      for (int cx = 0; cx < cw; cx += 2) {
        bool any = false;
        for (int k = 0; k < 4; ++k) {
          const int xx = cx + (k & 1), yy = cy + (k >> 1);
          if (xx < cw && yy < ch && taken[size_t(yy) * cw + xx]) any = true;
        }
        if (any) continue;
        float best = 0;
        int bx = -1, by = -1;
        for (int y = std::max(border, cy * cell); y < std::min(h - border, (cy + 2) * cell); ++y)
          for (int x = std::max(border, cx * cell); x < std::min(w - border, (cx + 2) * cell); ++x) {
            const float m = mag(x, y);
            if (m > float(opt.second_pass_factor) * thr_s(x / rs, y / rs) && m > best) {
              best = m;
              bx = x;
              by = y;
            }
          }
        if (bx >= 0) pts.emplace_back(float(bx), float(by));
      }
    return pts;
  };
  double cell = std::sqrt(double(w) * h / opt.target_points);
  std::vector<Eigen::Vector2f> pts;
  for (int attempt = 0; attempt < 3; ++attempt) {
    pts = select(std::max(2, int(std::lround(cell))));
    const double ratio = double(pts.size()) / opt.target_points;
    if (ratio > 0.8 && ratio < 1.25) break;
    cell *= std::clamp(std::sqrt(std::max(ratio, 0.05)), 0.5, 2.0);
  }
  return pts;
}

bool ImmaturePoint::Init(const FramePyramid& host, float pu, float pv) {
  const ImageF& img = host.image[0];
  if (pu < 4 || pv < 4 || pu > img.width() - 5 || pv > img.height() - 5) return false;
  u = pu;
  v = pv;
  gradient_structure.setZero();
  for (int i = 0; i < kPatternSize; ++i) {
    const int x = int(pu) + kPattern[i][0], y = int(pv) + kPattern[i][1];
    color[i] = img(x, y);
    const float gx = host.gx[0](x, y), gy = host.gy[0](x, y);
    const float g2 = gx * gx + gy * gy;
    weight[i] = std::sqrt(2500.0f / (2500.0f + g2));
    gradient_structure += Eigen::Vector2f(gx, gy) * Eigen::Vector2f(gx, gy).transpose();
  }
  return true;
}

namespace {

inline float Huber(float r, float k) {
  const float a = std::abs(r);
  return a < k ? r * r : k * (2 * a - k);
}

}  // namespace

TraceStatus TracePoint(ImmaturePoint* p, const PinholeCamera& cam, const FramePyramid& frame, const SE3& T_frame_host,
                       const AffineTransfer& transfer, const TracerOptions& opt) {
  if (p->status == TraceStatus::kOutOfBounds || p->status == TraceStatus::kOutlier) return p->status;
  const Mat3 K = cam.K();
  const Eigen::Vector3f pr = (K * T_frame_host.rotation() * K.inverse() * Vec3(p->u, p->v, 1.0)).cast<float>();
  const Eigen::Vector3f Kt = (K * T_frame_host.translation()).cast<float>();
  const float w = float(frame.image[0].width()), h = float(frame.image[0].height());
  auto project = [&](float rho) -> Eigen::Vector2f {
    const Eigen::Vector3f q = pr + Kt * rho;
    return {q.x() / q.z(), q.y() / q.z()};
  };
  const float margin = 5;
  auto inside = [&](const Eigen::Vector2f& x) { return x.x() > margin && x.y() > margin && x.x() < w - margin - 1 && x.y() < h - margin - 1; };
  const float rho_min = std::max(0.0f, p->idepth_min);
  if ((pr + Kt * rho_min).z() <= 0) return p->status = TraceStatus::kOutOfBounds;
  const Eigen::Vector2f a = project(rho_min);
  Eigen::Vector2f b;
  if (p->idepth_max >= 0) {
    if ((pr + Kt * p->idepth_max).z() <= 0) return p->status = TraceStatus::kSkipped;
    b = project(p->idepth_max);
  } else {
    const Eigen::Vector2f a2 = project(rho_min + 0.01f);
    Eigen::Vector2f d = a2 - a;
    if (d.norm() < 1e-6f) return p->status = TraceStatus::kSkipped;
    b = a + d.normalized() * float(opt.max_search_px);
  }
  if (!inside(a)) return p->status = TraceStatus::kOutOfBounds;
  Eigen::Vector2f seg = b - a;
  float dist = seg.norm();
  if (dist < float(opt.min_epipolar_length_px)) {
    if (p->idepth_max >= 0) return p->status = TraceStatus::kSkipped;
  }
  if (dist > float(opt.max_search_px)) {
    seg *= float(opt.max_search_px) / dist;
    dist = float(opt.max_search_px);
  }
  if (dist < 1e-3f) return p->status = TraceStatus::kSkipped;
  const Eigen::Vector2f dir = seg / dist;
  // Expected localisation error: large when the gradient is along the
  // perpendicular of the epipolar line (DSO's "errorInPixel").
  const Eigen::Vector2f nrm(-dir.y(), dir.x());
  const float ga = dir.dot(p->gradient_structure * dir), gb = nrm.dot(p->gradient_structure * nrm);
  const float err_px = std::min(10.0f, 0.2f + 0.2f * (ga + gb) / std::max(ga, 1e-6f));
  if (p->idepth_max >= 0 && err_px * 2.0f > dist) return p->status = TraceStatus::kBadCondition;

  const float alpha = float(transfer.alpha), beta = float(transfer.beta);
  const float k = float(opt.huber_threshold);
  auto energy_at = [&](const Eigen::Vector2f& x) {
    float e = 0;
    for (int i = 0; i < kPatternSize; ++i) {
      const float r = SampleBilinear(frame.image[0], x.x() + kPattern[i][0], x.y() + kPattern[i][1]) -
                      (alpha * p->color[i] + beta);
      e += p->weight[i] * Huber(r, k);
    }
    return e;
  };
  const int steps = int(std::ceil(dist)) + 1;
  std::vector<float> energies(steps, 1e30f);
  float best_e = 1e30f;
  int best_i = -1;
  for (int i = 0; i < steps; ++i) {
    const Eigen::Vector2f x = a + dir * std::min(float(i), dist);
    if (!inside(x)) continue;
    energies[i] = energy_at(x);
    if (energies[i] < best_e) {
      best_e = energies[i];
      best_i = i;
    }
  }
  if (best_i < 0) return p->status = TraceStatus::kOutOfBounds;
  float second = 1e30f;
  for (int i = 0; i < steps; ++i)
    if (std::abs(i - best_i) > 2) second = std::min(second, energies[i]);
  // Sub-pixel refinement along the line by Gauss-Newton.
  float s = std::min(float(best_i), dist);
  for (int it = 0; it < 3; ++it) {
    float H = 0, g = 0, e = 0;
    const Eigen::Vector2f x = a + dir * s;
    if (!inside(x)) break;
    for (int i = 0; i < kPatternSize; ++i) {
      const float xx = x.x() + kPattern[i][0], yy = x.y() + kPattern[i][1];
      const float val = SampleBilinear(frame.image[0], xx, yy);
      const float gx = SampleBilinear(frame.gx[0], xx, yy), gy = SampleBilinear(frame.gy[0], xx, yy);
      const float r = val - (alpha * p->color[i] + beta);
      const float hw = std::abs(r) < k ? 1.0f : k / std::abs(r);
      const float J = gx * dir.x() + gy * dir.y();
      H += p->weight[i] * hw * J * J;
      g += p->weight[i] * hw * J * r;
      e += p->weight[i] * Huber(r, k);
    }
    if (H < 1e-6f) break;
    const float step = std::clamp(-g / H, -0.5f, 0.5f);
    s = std::clamp(s + step, 0.0f, dist);
    best_e = std::min(best_e, e);
    if (std::abs(step) < 1e-3f) break;
  }
  if (best_e > float(opt.max_energy)) {
    // DSO gives a point one second chance before dropping it.
    if (p->status == TraceStatus::kOutlier || p->num_good_traces == 0) return p->status = TraceStatus::kOutlier;
    p->status = TraceStatus::kSkipped;
    return TraceStatus::kOutlier;
  }
  auto rho_of = [&](float along) {
    const Eigen::Vector2f x = a + dir * along;
    if (std::abs(dir.x()) > std::abs(dir.y()))
      return (pr.x() - x.x() * pr.z()) / (x.x() * Kt.z() - Kt.x());
    return (pr.y() - x.y() * pr.z()) / (x.y() * Kt.z() - Kt.y());
  };
  float r1 = rho_of(s - err_px), r2 = rho_of(s + err_px);
  if (!std::isfinite(r1) || !std::isfinite(r2)) return p->status = TraceStatus::kSkipped;
  if (r1 > r2) std::swap(r1, r2);
  p->idepth_min = std::max(0.0f, r1);
  p->idepth_max = std::max(p->idepth_min, r2);
  p->quality = second / std::max(best_e, 1e-3f);
  p->interval_px = 2 * err_px;
  p->num_good_traces++;
  return p->status = TraceStatus::kGood;
}

}  // namespace tandem::vo
