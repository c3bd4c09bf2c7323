#include "tandem/eval/trajectory_plot.h"

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <string>
#include <utility>
#include <vector>

#include "tandem/eval/bitmap_font.h"

namespace tandem::eval {
namespace {

constexpr Rgb8 kWhite{255, 255, 255};
constexpr Rgb8 kBlack{0, 0, 0};
constexpr Rgb8 kGrid{225, 225, 225};

void FillRect(ImageRgb* img, int x0, int y0, int x1, int y1, Rgb8 c) {
  for (int y = std::max(0, y0); y <= std::min(img->height() - 1, y1); ++y) {
    for (int x = std::max(0, x0); x <= std::min(img->width() - 1, x1); ++x) (*img)(x, y) = c;
  }
}

// Bresenham line stamped with a square brush of `thickness` pixels, clipped
// to [clip_x0, clip_x1] x [clip_y0, clip_y1].
struct Clip {
  int x0, y0, x1, y1;
};
void DrawLine(ImageRgb* img, int xa, int ya, int xb, int yb, Rgb8 c, int thickness, const Clip& clip) {
  const int dx = std::abs(xb - xa), sx = xa < xb ? 1 : -1;
  const int dy = -std::abs(yb - ya), sy = ya < yb ? 1 : -1;
  int err = dx + dy;
  const int lo = -(thickness - 1) / 2, hi = thickness / 2;
  while (true) {
    for (int oy = lo; oy <= hi; ++oy) {
      for (int ox = lo; ox <= hi; ++ox) {
        const int x = xa + ox, y = ya + oy;
        if (x >= clip.x0 && x <= clip.x1 && y >= clip.y0 && y <= clip.y1 && img->inside(x, y)) (*img)(x, y) = c;
      }
    }
    if (xa == xb && ya == yb) break;
    const int e2 = 2 * err;
    if (e2 >= dy) {
      err += dy;
      xa += sx;
    }
    if (e2 <= dx) {
      err += dx;
      ya += sy;
    }
  }
}

// 1, 2 or 5 times a power of ten, giving about `target` intervals over `range`.
double NiceStep(double range, int target) {
  const double raw = range / target;
  const double mag = std::pow(10.0, std::floor(std::log10(raw)));
  for (double f : {1.0, 2.0, 5.0, 10.0}) {
    if (f * mag >= raw) return f * mag;
  }
  return 10.0 * mag;
}

std::string FormatTick(double v, double step) {
  const int decimals = std::max(0, int(-std::floor(std::log10(step) + 1e-9)));
  if (std::abs(v) < 0.5 * step * 1e-6) v = 0.0;  // no "-0.0"
  char buf[32];
  std::snprintf(buf, sizeof(buf), "%.*f", decimals, v);
  return buf;
}

}  // namespace

Status TrajectoryPlotOptions::Validate() const {
  if (width < 200 || height < 150 || width > 10000 || height > 10000) {
    return InvalidArgument("plot size " + std::to_string(width) + "x" + std::to_string(height) +
                           " is outside 200x150 .. 10000x10000");
  }
  return Status::Ok();
}

StatusOr<ImageRgb> PlotTrajectories(const Trajectory& reference, const Trajectory& estimate_aligned,
                                    const TrajectoryPlotOptions& options) {
  TANDEM_RETURN_IF_ERROR(options.Validate());
  if (reference.empty()) return InvalidArgument("cannot plot an empty reference trajectory");

  // The two axes of largest ground-truth extent, in x, y, z order.
  Vec3 lo = reference[0].T_world_cam.translation(), hi = lo;
  for (const StampedPose& p : reference) {
    lo = lo.cwiseMin(p.T_world_cam.translation());
    hi = hi.cwiseMax(p.T_world_cam.translation());
  }
  const Vec3 extent = hi - lo;
  int drop = 0;
  extent.minCoeff(&drop);
  std::array<int, 2> axes{};
  for (int a = 0, k = 0; a < 3; ++a) {
    if (a != drop) axes[size_t(k++)] = a;
  }
  const char* const kAxisNames[3] = {"x", "y", "z"};

  double min_u = 1e300, max_u = -1e300, min_v = 1e300, max_v = -1e300;
  for (const Trajectory* traj : {&reference, &estimate_aligned}) {
    for (const StampedPose& p : *traj) {
      const Vec3& t = p.T_world_cam.translation();
      if (!t.allFinite()) continue;
      min_u = std::min(min_u, t[axes[0]]);
      max_u = std::max(max_u, t[axes[0]]);
      min_v = std::min(min_v, t[axes[1]]);
      max_v = std::max(max_v, t[axes[1]]);
    }
  }

  const int scale = options.width >= 600 ? 2 : 1;
  const int text_h = TextHeight(scale);
  const int left = 14 * kGlyphAdvance * scale / 2 + 20, right = 20;
  const int top = 2 * text_h + 20, bottom = 2 * text_h + 30;
  const int plot_w = options.width - left - right, plot_h = options.height - top - bottom;
  // Equal metres per pixel on both axes, 5 % margin, at least 1 mm of range.
  const double range_u = std::max(max_u - min_u, 1e-3), range_v = std::max(max_v - min_v, 1e-3);
  const double m_per_px = 1.05 * std::max(range_u / plot_w, range_v / plot_h);
  const double centre_u = 0.5 * (min_u + max_u), centre_v = 0.5 * (min_v + max_v);
  const double u0 = centre_u - 0.5 * plot_w * m_per_px, v0 = centre_v - 0.5 * plot_h * m_per_px;
  auto to_px = [&](double u) { return left + int(std::lround((u - u0) / m_per_px)); };
  auto to_py = [&](double v) { return top + plot_h - 1 - int(std::lround((v - v0) / m_per_px)); };

  ImageRgb img(options.width, options.height, kWhite);
  const Clip plot_clip{left, top, left + plot_w - 1, top + plot_h - 1};
  const Clip all{0, 0, options.width - 1, options.height - 1};

  // Grid, ticks and tick labels.
  const double step = NiceStep(std::max(plot_w, plot_h) * m_per_px, 8);
  for (double u = std::ceil(u0 / step) * step; u <= u0 + plot_w * m_per_px; u += step) {
    const int x = to_px(u);
    DrawLine(&img, x, top, x, top + plot_h - 1, kGrid, 1, plot_clip);
    DrawLine(&img, x, top + plot_h, x, top + plot_h + 5, kBlack, 1, all);
    const std::string label = FormatTick(u, step);
    DrawText(&img, x - TextWidth(label, scale) / 2, top + plot_h + 9, label, kBlack, scale);
  }
  for (double v = std::ceil(v0 / step) * step; v <= v0 + plot_h * m_per_px; v += step) {
    const int y = to_py(v);
    DrawLine(&img, left, y, left + plot_w - 1, y, kGrid, 1, plot_clip);
    DrawLine(&img, left - 6, y, left - 1, y, kBlack, 1, all);
    const std::string label = FormatTick(v, step);
    DrawText(&img, left - 10 - TextWidth(label, scale), y - text_h / 2, label, kBlack, scale);
  }
  // Frame.
  DrawLine(&img, left - 1, top - 1, left + plot_w, top - 1, kBlack, 1, all);
  DrawLine(&img, left - 1, top + plot_h, left + plot_w, top + plot_h, kBlack, 1, all);
  DrawLine(&img, left - 1, top - 1, left - 1, top + plot_h, kBlack, 1, all);
  DrawLine(&img, left + plot_w, top - 1, left + plot_w, top + plot_h, kBlack, 1, all);
  // Axis names.
  const std::string x_name = std::string(kAxisNames[axes[0]]) + " [m]";
  const std::string y_name = std::string(kAxisNames[axes[1]]) + " [m]";
  DrawText(&img, left + plot_w / 2 - TextWidth(x_name, scale) / 2, options.height - text_h - 6, x_name, kBlack, scale);
  DrawText(&img, 6, top - text_h - 8, y_name, kBlack, scale);

  // Trajectories: reference below, estimate on top.
  const int thickness = scale;
  auto draw_traj = [&](const Trajectory& traj, Rgb8 color) {
    bool have_prev = false;
    int px = 0, py = 0;
    for (const StampedPose& p : traj) {
      const Vec3& t = p.T_world_cam.translation();
      if (!t.allFinite()) {
        have_prev = false;
        continue;
      }
      const int x = to_px(t[axes[0]]), y = to_py(t[axes[1]]);
      if (have_prev) DrawLine(&img, px, py, x, y, color, thickness, plot_clip);
      else DrawLine(&img, x, y, x, y, color, thickness, plot_clip);
      px = x;
      py = y;
      have_prev = true;
    }
  };
  draw_traj(reference, kPlotReferenceColor);
  draw_traj(estimate_aligned, kPlotEstimateColor);

  // Legend, top-left inside the plot.
  const int legend_w = 40 + 10 + TextWidth(std::max(options.reference_label, options.estimate_label,
                                                    [](const std::string& a, const std::string& b) {
                                                      return a.size() < b.size();
                                                    }),
                                           scale);
  const int lx = left + 10, ly = top + 10, row_h = text_h + 8;
  FillRect(&img, lx, ly, lx + legend_w + 16, ly + 2 * row_h + 10, kWhite);
  const Clip legend_clip{lx, ly, lx + legend_w + 16, ly + 2 * row_h + 10};
  DrawLine(&img, lx, ly, lx + legend_w + 16, ly, kBlack, 1, legend_clip);
  DrawLine(&img, lx, ly + 2 * row_h + 10, lx + legend_w + 16, ly + 2 * row_h + 10, kBlack, 1, legend_clip);
  DrawLine(&img, lx, ly, lx, ly + 2 * row_h + 10, kBlack, 1, legend_clip);
  DrawLine(&img, lx + legend_w + 16, ly, lx + legend_w + 16, ly + 2 * row_h + 10, kBlack, 1, legend_clip);
  int row_y = ly + 9;
  for (const auto& [label, color] :
       {std::pair{options.reference_label, kPlotReferenceColor}, std::pair{options.estimate_label, kPlotEstimateColor}}) {
    DrawLine(&img, lx + 8, row_y + text_h / 2, lx + 48, row_y + text_h / 2, color, 2 * thickness, all);
    DrawText(&img, lx + 58, row_y, label, kBlack, scale);
    row_y += row_h;
  }

  // Title.
  DrawText(&img, options.width / 2 - TextWidth(options.title, scale) / 2, 8, options.title, kBlack, scale);
  return img;
}

}  // namespace tandem::eval
