#include "tandem/render/renderer.h"

#include <algorithm>
#include <atomic>
#include <cmath>
#include <string>
#include <thread>

#include "tandem/render/internal/shading.h"
#include "tandem/render/random.h"

namespace tandem::render {
namespace {

constexpr int kSubpixelBits = 8;
constexpr double kSubpixelScale = 1 << kSubpixelBits;
constexpr int kBandRows = 16;
constexpr double kGuardBandPx = 1.0;

// A projected (sub-)triangle in fixed point, counter-clockwise in the sense
// that all three edge functions are positive inside.
struct ScreenTriangle {
  int64_t x[3], y[3];
  int min_x, max_x, min_y, max_y;  // covered pixel range, clamped to the image
  int plane;                       // index into Setup::planes
};

// Inverse depth of a mesh triangle's plane as a function of the pixel:
// 1 / z = a u + b v + c (exact for a pinhole camera).
struct PlaneCoefficients {
  double a, b, c;
  int triangle;
};

inline int64_t FloorDiv(int64_t a, int64_t b) {  // b > 0
  return a >= 0 ? a / b : -((-a + b - 1) / b);
}
inline int64_t CeilDiv(int64_t a, int64_t b) { return -FloorDiv(-a, b); }

template <typename Fn>
void ParallelFor(int num_threads, int num_jobs, const Fn& fn) {
  std::atomic<int> next{0};
  auto worker = [&] {
    for (int job = next.fetch_add(1); job < num_jobs; job = next.fetch_add(1)) fn(job);
  };
  const int extra = std::min(num_threads, num_jobs) - 1;
  std::vector<std::thread> threads;
  threads.reserve(size_t(std::max(0, extra)));
  for (int i = 0; i < extra; ++i) threads.emplace_back(worker);
  worker();
  for (std::thread& t : threads) t.join();
}

static_assert(sizeof(Rgb8) == 3, "RGB rows are written as bytes");

}  // namespace

PinholeCamera DefaultCamera() {
  PinholeCamera camera;
  camera.width = 640;
  camera.height = 480;
  camera.fx = camera.fy = 420.0;
  camera.cx = 319.5;
  camera.cy = 239.5;
  return camera;
}

Status RenderOptions::Validate() const {
  if (num_threads < 0 || num_threads > 256) return InvalidArgument("RenderOptions.num_threads: must lie in [0, 256]");
  if (!(near_plane_m > 1e-4) || near_plane_m > 1.0) {
    return InvalidArgument("RenderOptions.near_plane_m: must lie in (1e-4, 1] m");
  }
  return Status::Ok();
}

Status PhotometricParams::Validate() const {
  if (!(exposure_gain > 0.0) || exposure_gain > 1e3) {
    return InvalidArgument("PhotometricParams.exposure_gain: must lie in (0, 1000]");
  }
  if (!(vignetting_strength >= 0.0 && vignetting_strength <= 1.0)) {
    return InvalidArgument("PhotometricParams.vignetting_strength: must lie in [0, 1]");
  }
  if (!(gamma >= 0.2 && gamma <= 5.0)) return InvalidArgument("PhotometricParams.gamma: must lie in [0.2, 5]");
  if (!(noise_sigma >= 0.0 && noise_sigma <= 100.0)) {
    return InvalidArgument("PhotometricParams.noise_sigma: must lie in [0, 100] levels");
  }
  return Status::Ok();
}

// Per-call working memory.
struct Renderer::Frame {
  std::vector<PlaneCoefficients> planes;
  std::vector<ScreenTriangle> triangles;
  std::vector<std::vector<int>> bands;  // screen triangles overlapping each row band
  std::vector<float> inverse_depth;     // z-buffer (1/z; 0 = empty)
  std::vector<int> plane_of_pixel;      // -1 = nothing hit
  std::vector<float> radiance;          // 3 per pixel, linear
};

struct Renderer::PassOutput {
  float* radiance = nullptr;        // 3 per pixel, linear; null = do not shade
  bool accumulate = false;          // add to radiance instead of overwriting
  float radiance_scale = 1.0f;      // applied to what is written or added
  DepthMap* depth = nullptr;        // null = no depth
  const PhotometricParams* finish = nullptr;  // then convert rows of radiance into rgb
  const std::vector<float>* response_lut = nullptr;
  ImageRgb* rgb = nullptr;
};

Renderer::~Renderer() = default;

std::unique_ptr<Renderer::Frame> Renderer::AcquireFrame() const {
  std::lock_guard<std::mutex> lock(pool_mutex_);
  if (pool_.empty()) return std::make_unique<Frame>();
  std::unique_ptr<Frame> frame = std::move(pool_.back());
  pool_.pop_back();
  return frame;
}

void Renderer::ReleaseFrame(std::unique_ptr<Frame> frame) const {
  std::lock_guard<std::mutex> lock(pool_mutex_);
  pool_.push_back(std::move(frame));
}

Renderer::Renderer(const Scene& scene, const PinholeCamera& camera, RenderOptions options)
    : scene_(scene), camera_(camera), options_(options) {
  options_.num_threads = std::clamp(options_.num_threads, 0, 256);
  if (!(options_.near_plane_m > 1e-4)) options_.near_plane_m = 1e-4;
}

int Renderer::NumThreads() const {
  if (options_.num_threads > 0) return options_.num_threads;
  return std::max(1, int(std::thread::hardware_concurrency()));
}

void Renderer::RenderPass(const SE3& T_world_cam, const PassOutput& output, Frame* frame) const {
  const int W = camera_.width, H = camera_.height;
  const double fx = camera_.fx, fy = camera_.fy, cx = camera_.cx, cy = camera_.cy;
  const TriangleMesh& mesh = scene_.mesh();
  const SE3 T_cam_world = T_world_cam.inverse();
  const Mat3 R_cw = T_cam_world.rotation();
  const Vec3 t_cw = T_cam_world.translation();

  // --- Setup: camera-space vertices, culling, clipping, projection, binning.
  std::vector<Eigen::Vector3d> p_cam(mesh.vertices.size());
  for (size_t i = 0; i < mesh.vertices.size(); ++i) p_cam[i] = R_cw * mesh.vertices[i].cast<double>() + t_cw;

  // Clip planes (camera frame) k . p >= 0: near, left, right, top, bottom.
  const double g = kGuardBandPx;
  const Eigen::Vector4d clip[5] = {
      {0, 0, 1, -options_.near_plane_m},
      {fx, 0, cx + 0.5 + g, 0},
      {-fx, 0, W - 0.5 + g - cx, 0},
      {0, fy, cy + 0.5 + g, 0},
      {0, -fy, H - 0.5 + g - cy, 0},
  };
  auto clip_value = [&](int k, const Eigen::Vector3d& p) { return clip[k].head<3>().dot(p) + clip[k][3]; };

  frame->planes.clear();
  frame->triangles.clear();
  const int num_bands = (H + kBandRows - 1) / kBandRows;
  frame->bands.assign(size_t(num_bands), {});

  auto emit = [&](const Eigen::Vector3d& a, const Eigen::Vector3d& b, const Eigen::Vector3d& c, int plane) {
    ScreenTriangle st;
    const Eigen::Vector3d* v[3] = {&a, &b, &c};
    for (int k = 0; k < 3; ++k) {
      st.x[k] = std::llround((fx * v[k]->x() / v[k]->z() + cx) * kSubpixelScale);
      st.y[k] = std::llround((fy * v[k]->y() / v[k]->z() + cy) * kSubpixelScale);
    }
    const int64_t area = (st.x[1] - st.x[0]) * (st.y[2] - st.y[0]) - (st.y[1] - st.y[0]) * (st.x[2] - st.x[0]);
    if (area == 0) return;
    if (area < 0) {
      std::swap(st.x[1], st.x[2]);
      std::swap(st.y[1], st.y[2]);
    }
    const int64_t one = int64_t(1) << kSubpixelBits;
    const int64_t min_x = std::min({st.x[0], st.x[1], st.x[2]}), max_x = std::max({st.x[0], st.x[1], st.x[2]});
    const int64_t min_y = std::min({st.y[0], st.y[1], st.y[2]}), max_y = std::max({st.y[0], st.y[1], st.y[2]});
    st.min_x = int(std::max<int64_t>(0, CeilDiv(min_x, one)));
    st.max_x = int(std::min<int64_t>(W - 1, FloorDiv(max_x, one)));
    st.min_y = int(std::max<int64_t>(0, CeilDiv(min_y, one)));
    st.max_y = int(std::min<int64_t>(H - 1, FloorDiv(max_y, one)));
    if (st.min_x > st.max_x || st.min_y > st.max_y) return;
    st.plane = plane;
    const int index = int(frame->triangles.size());
    frame->triangles.push_back(st);
    for (int band = st.min_y / kBandRows; band <= st.max_y / kBandRows; ++band) frame->bands[size_t(band)].push_back(index);
  };

  for (size_t t = 0; t < mesh.triangles.size(); ++t) {
    const Eigen::Vector3i& tri = mesh.triangles[t];
    const Eigen::Vector3d& v0 = p_cam[size_t(tri[0])];
    const Eigen::Vector3d& v1 = p_cam[size_t(tri[1])];
    const Eigen::Vector3d& v2 = p_cam[size_t(tri[2])];
    const Eigen::Vector3d n = (v1 - v0).cross(v2 - v0);
    const double d = n.dot(v0);
    // Back faces (and planes through the centre) are invisible in closed meshes.
    if (!(d < -1e-12 * n.norm())) continue;

    int outside_all = 0x1F, inside_all = 0x1F;
    for (const Eigen::Vector3d* v : {&v0, &v1, &v2}) {
      int outside = 0;
      for (int k = 0; k < 5; ++k) outside |= (clip_value(k, *v) < 0) << k;
      outside_all &= outside;
      inside_all &= ~outside;
    }
    if (outside_all != 0) continue;

    const int plane = int(frame->planes.size());
    frame->planes.push_back({n.x() / (fx * d), n.y() / (fy * d), (n.z() - n.x() * cx / fx - n.y() * cy / fy) / d, int(t)});
    if (inside_all == 0x1F) {
      emit(v0, v1, v2, plane);
      continue;
    }
    // Sutherland-Hodgman against the planes the triangle crosses.
    Eigen::Vector3d polygon[12], scratch[12];
    int count = 3;
    polygon[0] = v0, polygon[1] = v1, polygon[2] = v2;
    for (int k = 0; k < 5 && count > 0; ++k) {
      if ((inside_all >> k) & 1) continue;
      int out = 0;
      for (int i = 0; i < count; ++i) {
        const Eigen::Vector3d& a = polygon[i];
        const Eigen::Vector3d& b = polygon[(i + 1) % count];
        const double fa = clip_value(k, a), fb = clip_value(k, b);
        if (fa >= 0) scratch[out++] = a;
        if ((fa >= 0) != (fb >= 0)) scratch[out++] = a + (b - a) * (fa / (fa - fb));
      }
      count = out;
      std::copy(scratch, scratch + count, polygon);
    }
    for (int i = 1; i + 1 < count; ++i) emit(polygon[0], polygon[i], polygon[i + 1], plane);
  }

  // --- Per band: rasterise into the z-buffer, then shade the band.
  const size_t num_pixels = size_t(W) * H;
  frame->inverse_depth.resize(num_pixels);  // cleared per band below
  frame->plane_of_pixel.resize(num_pixels);

  // Per-frame shading constants (float; world coordinates of a room fit easily).
  const Eigen::Matrix3f R_wc = T_world_cam.rotation().cast<float>();
  const Eigen::Vector3f t_wc = T_world_cam.translation().cast<float>();
  const std::vector<Surface>& surfaces = scene_.surfaces();
  std::vector<Eigen::Matrix3f> R_local_world(surfaces.size());
  std::vector<Eigen::Vector3f> t_local_world(surfaces.size());
  for (size_t s = 0; s < surfaces.size(); ++s) {
    R_local_world[s] = surfaces[s].T_local_world.rotation().cast<float>();
    t_local_world[s] = surfaces[s].T_local_world.translation().cast<float>();
  }
  std::vector<internal::LightF> lights;
  for (const PointLight& l : scene_.lights()) {
    lights.push_back({l.position_world.cast<float>(), float(l.intensity), float(1.0 / (l.falloff_m * l.falloff_m))});
  }
  const float ambient = float(scene_.ambient());
  const std::vector<int>& triangle_surface = scene_.triangle_surface();
  const std::vector<NormalKind>& normal_kind = scene_.triangle_normal_kind();
  const std::vector<Eigen::Vector3f>& triangle_normals = scene_.triangle_normals();
  std::vector<float> ray_x(static_cast<size_t>(W));
  for (int x = 0; x < W; ++x) ray_x[size_t(x)] = float((x - cx) / fx);

  ParallelFor(NumThreads(), num_bands, [&](int band) {
    const int y0 = band * kBandRows, y1 = std::min(H, y0 + kBandRows);
    std::fill(frame->inverse_depth.begin() + ptrdiff_t(y0) * W, frame->inverse_depth.begin() + ptrdiff_t(y1) * W, 0.0f);
    std::fill(frame->plane_of_pixel.begin() + ptrdiff_t(y0) * W, frame->plane_of_pixel.begin() + ptrdiff_t(y1) * W, -1);
    for (int index : frame->bands[size_t(band)]) {
      const ScreenTriangle& st = frame->triangles[size_t(index)];
      const PlaneCoefficients& pc = frame->planes[size_t(st.plane)];
      int64_t edge_dx[3], edge_dy[3], bias[3];
      for (int e = 0; e < 3; ++e) {
        const int f = (e + 1) % 3;
        edge_dx[e] = st.x[f] - st.x[e];
        edge_dy[e] = st.y[f] - st.y[e];
        const bool top_left = edge_dy[e] < 0 || (edge_dy[e] == 0 && edge_dx[e] > 0);
        bias[e] = top_left ? 0 : -1;
      }
      const float a = float(pc.a);
      for (int y = std::max(y0, st.min_y); y <= std::min(y1 - 1, st.max_y); ++y) {
        const int64_t py = int64_t(y) << kSubpixelBits;
        int64_t lo = st.min_x, hi = st.max_x;
        for (int e = 0; e < 3; ++e) {
          // E(x) = dx (py - ey) - dy (x * 2^s - ex) + bias >= 0
          const int64_t c = edge_dx[e] * (py - st.y[e]) + edge_dy[e] * st.x[e] + bias[e];
          const int64_t slope = -edge_dy[e] * (int64_t(1) << kSubpixelBits);
          if (slope > 0) {
            lo = std::max(lo, CeilDiv(-c, slope));
          } else if (slope < 0) {
            hi = std::min(hi, FloorDiv(c, -slope));
          } else if (c < 0) {
            hi = lo - 1;
          }
        }
        if (lo > hi) continue;
        float* zrow = frame->inverse_depth.data() + size_t(y) * W;
        int* idrow = frame->plane_of_pixel.data() + size_t(y) * W;
        const float base = float(pc.a * double(lo) + pc.b * y + pc.c);
        const int plane_index = st.plane;
        const int x0 = int(lo), n = int(hi - lo) + 1;
        float* z = zrow + x0;
        int* id = idrow + x0;
        // Branch-free so that the compiler vectorises the depth test.
        for (int i = 0; i < n; ++i) {
          const float iz = base + a * float(i);
          const bool closer = iz > z[i];
          z[i] = closer ? iz : z[i];
          id[i] = closer ? plane_index : id[i];
        }
      }
    }
    // Shade.
    for (int y = y0; y < y1; ++y) {
      const int* idrow = frame->plane_of_pixel.data() + size_t(y) * W;
      const float ray_y = float((y - cy) / fy);
      float* rad = output.radiance ? output.radiance + 3 * size_t(y) * W : nullptr;
      float* depth_row = output.depth ? output.depth->row(y) : nullptr;
      const float scale = output.radiance_scale;
      for (int x = 0; x < W; ++x) {
        const int plane = idrow[x];
        if (plane < 0) {
          if (depth_row) depth_row[x] = 0.0f;
          if (rad && !output.accumulate) rad[3 * x] = rad[3 * x + 1] = rad[3 * x + 2] = 0.0f;
          continue;
        }
        const PlaneCoefficients& pc = frame->planes[size_t(plane)];
        const double z = 1.0 / (pc.a * x + pc.b * y + pc.c);
        if (depth_row) depth_row[x] = float(z);
        if (!rad) continue;
        const float zf = float(z);
        const Eigen::Vector3f p_world = R_wc * Eigen::Vector3f(ray_x[size_t(x)] * zf, ray_y * zf, zf) + t_wc;
        const size_t tri = size_t(pc.triangle);
        const size_t s = size_t(triangle_surface[tri]);
        const Eigen::Vector3f p_local = R_local_world[s] * p_world + t_local_world[s];
        const Eigen::Vector3f n_world = internal::ShadingNormal(int(normal_kind[tri]), triangle_normals[tri], p_local,
                                                                R_local_world[s].transpose());
        const Eigen::Vector3f albedo = EvaluateAlbedo(surfaces[s].material, p_local, R_local_world[s] * n_world);
        const Eigen::Vector3f L = internal::Shade(albedo, p_world, n_world, ambient, lights.data(), int(lights.size()));
        if (output.accumulate) {
          rad[3 * x] += scale * L.x();
          rad[3 * x + 1] += scale * L.y();
          rad[3 * x + 2] += scale * L.z();
        } else {
          rad[3 * x] = scale * L.x();
          rad[3 * x + 1] = scale * L.y();
          rad[3 * x + 2] = scale * L.z();
        }
      }
    }
    if (output.finish) FinishRows(y0, y1, output.radiance, *output.finish, *output.response_lut, output.rgb);
  });
}

namespace {

// Response curve x^(1/gamma) scaled to [0, 255] as a table over [0, 1]
// (pow per pixel and channel would dominate); empty for gamma 1.
constexpr int kLutSize = 4096;
std::vector<float> ResponseLut(const PhotometricParams& params) {
  std::vector<float> lut;
  if (params.gamma == 1.0) return lut;
  lut.resize(kLutSize + 1);
  for (int i = 0; i <= kLutSize; ++i) lut[size_t(i)] = float(255.0 * std::pow(double(i) / kLutSize, 1.0 / params.gamma));
  return lut;
}

}  // namespace

void Renderer::FinishRows(int y0, int y1, const float* radiance, const PhotometricParams& params,
                          const std::vector<float>& lut, ImageRgb* rgb) const {
  const int W = camera_.width;
  const float gain = float(params.exposure_gain);
  const float strength = float(params.vignetting_strength);
  const float sigma = float(params.noise_sigma);
  const bool clean = params.IsClean();
  for (int y = y0; y < y1; ++y) {
    const float* rad = radiance + 3 * size_t(y) * W;
    uint8_t* row = reinterpret_cast<uint8_t*>(rgb->row(y));
    if (clean) {
      for (int i = 0; i < 3 * W; ++i) row[i] = uint8_t(std::clamp(rad[i], 0.0f, 1.0f) * 255.0f + 0.5f);
      continue;
    }
    // Per-row generator: the pattern does not depend on the thread count.
    Rng rng(MixSeed(params.noise_seed, uint64_t(y)));
    const float yn = float((y - camera_.cy) / camera_.fy);
    for (int x = 0; x < W; ++x) {
      const float xn = float((x - camera_.cx) / camera_.fx);
      const float cos2 = 1.0f / (1.0f + xn * xn + yn * yn);
      const float scale = gain * (1.0f - strength * (1.0f - cos2 * cos2));
      for (int c = 0; c < 3; ++c) {
        const float linear = std::clamp(rad[3 * x + c] * scale, 0.0f, 1.0f);
        float v;
        if (lut.empty()) {
          v = 255.0f * linear;
        } else {
          const float f = linear * kLutSize;
          const int i = std::min(int(f), kLutSize - 1);
          v = lut[size_t(i)] + (lut[size_t(i) + 1] - lut[size_t(i)]) * (f - float(i));
        }
        if (sigma > 0.0f) v += sigma * float(rng.Normal());
        row[3 * x + c] = uint8_t(std::clamp(v, 0.0f, 255.0f) + 0.5f);
      }
    }
  }
}

RenderedFrame Renderer::Render(const SE3& T_world_cam, const PhotometricParams& photometric) const {
  return RenderBlurred(T_world_cam, {}, photometric);
}

RenderedFrame Renderer::RenderBlurred(const SE3& T_world_cam, const std::vector<SE3>& shutter_poses,
                                      const PhotometricParams& photometric) const {
  const int W = camera_.width, H = camera_.height;
  RenderedFrame out;
  out.rgb = ImageRgb(W, H);
  out.depth = DepthMap(W, H);
  const std::vector<float> lut = ResponseLut(photometric);
  std::unique_ptr<Frame> frame = AcquireFrame();
  frame->radiance.resize(3 * size_t(W) * H);
  PassOutput pass;
  pass.radiance = frame->radiance.data();
  pass.rgb = &out.rgb;
  pass.response_lut = &lut;
  if (shutter_poses.empty()) {
    pass.depth = &out.depth;
    pass.finish = &photometric;
    RenderPass(T_world_cam, pass, frame.get());
  } else {
    // Mean radiance over the shutter; each band is finished in the last pass.
    pass.radiance_scale = 1.0f / float(shutter_poses.size());
    for (size_t k = 0; k < shutter_poses.size(); ++k) {
      pass.accumulate = k > 0;
      pass.finish = k + 1 == shutter_poses.size() ? &photometric : nullptr;
      RenderPass(shutter_poses[k], pass, frame.get());
    }
    PassOutput depth_pass;
    depth_pass.depth = &out.depth;
    RenderPass(T_world_cam, depth_pass, frame.get());
  }
  ReleaseFrame(std::move(frame));
  if (options_.compute_gray) out.gray = ToGray(out.rgb);
  return out;
}

}  // namespace tandem::render
