// tandem_bench_depth_png: what coding the server's rendered depth as a 16-bit
// PNG costs at each libpng setting (the "of which depth PNG" stage of a
// window). Renders a synthetic room at 640x480, fuses keyframes into the CPU
// TSDF at ground-truth poses and ray-casts each keyframe's depth after its
// fusion, as the service does; codes the depth as the service does
// (DepthToU16 at the service's scale, then PNG) with every filter / zlib
// level / zlib strategy in the same run, on one thread. Prints per frame
// (median over frames and repeats): encode and decode (DecodePng16, what the
// client runs) milliseconds and KiB, and the service's own EncodePng16.
// Every coded image is decoded and checked for exact equality.
//
// Depth sources: "render" (the renderer's depth: dense, exact), "raycast"
// (ray-cast of the TSDF fused from the renderer's depth: holes where unseen
// or out of range) and "raycast-noisy" (the same, fused from depth with 1 %
// multiplicative Gaussian noise, closer to MVS depth).
//
//   tandem_bench_depth_png [--seed S] [--keyframes N] [--every K] [--repeats R] [--quick]
#include <png.h>
#include <zlib.h>

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <random>
#include <string>
#include <vector>

#include "tandem/render/renderer.h"
#include "tandem/render/scene.h"
#include "tandem/render/trajectory.h"
#include "tandem/service/image_codec.h"
#include "tandem/tsdf/tsdf_map.h"

namespace {

using namespace tandem;
using Clock = std::chrono::steady_clock;

double MsSince(Clock::time_point t) { return std::chrono::duration<double, std::milli>(Clock::now() - t).count(); }

int Fail(const std::string& what) {
  std::fprintf(stderr, "tandem_bench_depth_png: %s\n", what.c_str());
  return 1;
}

double Median(std::vector<double> v) {
  if (v.empty()) return 0;
  std::sort(v.begin(), v.end());
  const size_t n = v.size();
  return n % 2 ? v[n / 2] : 0.5 * (v[n / 2 - 1] + v[n / 2]);
}

struct Setting {
  int filters;   // png_set_filter mask; -1 = libpng's default (adaptive, all five)
  int level;     // png_set_compression_level
  int strategy;  // png_set_compression_strategy; -1 = libpng's default (Z_FILTERED when filtering)
};

const char* FilterName(int f) {
  switch (f) {
    case -1: return "default(all)";
    case PNG_FILTER_NONE: return "NONE";
    case PNG_FILTER_SUB: return "SUB";
    case PNG_FILTER_UP: return "UP";
    case PNG_FILTER_AVG: return "AVG";
    case PNG_FILTER_PAETH: return "PAETH";
    case PNG_FILTER_SUB | PNG_FILTER_UP: return "SUB|UP";
    default: return "?";
  }
}
const char* StrategyName(int s) {
  switch (s) {
    case -1: return "default";
    case Z_DEFAULT_STRATEGY: return "Z_DEFAULT";
    case Z_FILTERED: return "Z_FILTERED";
    case Z_RLE: return "Z_RLE";
    case Z_HUFFMAN_ONLY: return "Z_HUFFMAN";
    default: return "?";
  }
}

void PngWrite(png_structp png, png_bytep data, png_size_t length) {
  static_cast<std::string*>(png_get_io_ptr(png))->append(reinterpret_cast<const char*>(data), length);
}
void PngFlush(png_structp) {}
void PngError(png_structp png, png_const_charp msg) {
  std::fprintf(stderr, "libpng: %s\n", msg);
  png_longjmp(png, 1);
}

// A 16-bit grey PNG of `image` with setting `s` (the service's EncodePngRaw
// with the setting's calls added).
bool Encode(const ImageU16& image, const Setting& s, std::string* out) {
  out->clear();
  png_structp png = png_create_write_struct(PNG_LIBPNG_VER_STRING, nullptr, PngError, nullptr);
  if (png == nullptr) return false;
  png_infop info = png_create_info_struct(png);
  std::vector<png_bytep> rows(size_t(image.height()));
  if (setjmp(png_jmpbuf(png))) {
    png_destroy_write_struct(&png, &info);
    return false;
  }
  png_set_write_fn(png, out, PngWrite, PngFlush);
  png_set_compression_level(png, s.level);
  if (s.filters >= 0) png_set_filter(png, PNG_FILTER_TYPE_BASE, s.filters);
  if (s.strategy >= 0) png_set_compression_strategy(png, s.strategy);
  png_set_IHDR(png, info, png_uint_32(image.width()), png_uint_32(image.height()), 16, PNG_COLOR_TYPE_GRAY,
               PNG_INTERLACE_NONE, PNG_COMPRESSION_TYPE_DEFAULT, PNG_FILTER_TYPE_DEFAULT);
  png_write_info(png, info);
  png_set_swap(png);
  for (int y = 0; y < image.height(); ++y) {
    rows[size_t(y)] = const_cast<png_bytep>(reinterpret_cast<const png_byte*>(image.row(y)));
  }
  png_write_image(png, rows.data());
  png_write_end(png, nullptr);
  png_destroy_write_struct(&png, &info);
  return true;
}

struct Source {
  std::string name;
  std::vector<ImageU16> frames;
  double valid_share = 0;
};

struct Row {
  double encode_ms = 0, decode_ms = 0, kib = 0;
};

// Codes every frame of `src` `repeats` times with `encode`; medians per frame.
template <typename EncodeFn>
bool Measure(const Source& src, int repeats, EncodeFn encode, Row* row) {
  std::vector<double> enc, dec;
  double bytes = 0;
  std::string out;
  for (int r = 0; r < repeats; ++r) {
    for (const ImageU16& f : src.frames) {
      auto t0 = Clock::now();
      if (!encode(f, &out)) return false;
      enc.push_back(MsSince(t0));
      t0 = Clock::now();
      auto back = service::DecodePng16(out);
      dec.push_back(MsSince(t0));
      if (!back.ok() || back->width() != f.width() || back->height() != f.height() ||
          std::memcmp(back->data(), f.data(), f.size() * sizeof(uint16_t)) != 0) {
        std::fprintf(stderr, "tandem_bench_depth_png: round trip is not exact\n");
        return false;
      }
      if (r == 0) bytes += double(out.size());
    }
  }
  row->encode_ms = Median(enc);
  row->decode_ms = Median(dec);
  row->kib = bytes / double(src.frames.size()) / 1024.0;
  return true;
}

}  // namespace

int main(int argc, char** argv) {
  uint64_t seed = 1;
  int keyframes = 8, every = 10, repeats = 3;
  bool quick = false;
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    auto next = [&]() -> const char* {
      if (i + 1 >= argc) {
        std::fprintf(stderr, "tandem_bench_depth_png: %s needs a value\n", a.c_str());
        std::exit(2);
      }
      return argv[++i];
    };
    if (a == "--seed") seed = std::strtoull(next(), nullptr, 10);
    else if (a == "--keyframes") keyframes = std::atoi(next());
    else if (a == "--every") every = std::atoi(next());
    else if (a == "--repeats") repeats = std::atoi(next());
    else if (a == "--quick") quick = true;
    else if (a == "-h" || a == "--help") {
      std::printf("usage: tandem_bench_depth_png [--seed S] [--keyframes N] [--every K] [--repeats R] [--quick]\n"
                  "  --quick: only the filter rows at level 3 and the strategy rows with filter UP\n");
      return 0;
    } else {
      std::fprintf(stderr, "tandem_bench_depth_png: unknown argument %s (try --help)\n", a.c_str());
      return 2;
    }
  }
  if (keyframes < 1 || every < 1 || repeats < 1) return Fail("--keyframes, --every and --repeats must be positive");

  auto scene = render::GenerateScene({}, seed);
  if (!scene.ok()) return Fail(scene.status().ToString());
  render::TrajectoryOptions topt;
  topt.num_frames = keyframes * every;
  auto poses = render::GenerateTrajectory(*scene, topt, seed);
  if (!poses.ok()) return Fail(poses.status().ToString());
  const PinholeCamera camera = render::DefaultCamera();
  render::Renderer renderer(*scene, camera);
  // The service's map defaults (configs/server/server.yaml) and its scale
  // (session.cpp RenderScale at max_depth 10 m: 5000 per metre).
  tsdf::TsdfOptions to;
  to.voxel_size_m = 0.01f;
  to.truncation_m = 0.04f;
  const float max_depth = 10.0f;
  const double scale = std::min(5000.0, std::floor(65535.0 / max_depth));
  auto map = tsdf::TsdfMap::Create(to);
  auto noisy_map = tsdf::TsdfMap::Create(to);
  if (!map.ok()) return Fail(map.status().ToString());
  if (!noisy_map.ok()) return Fail(noisy_map.status().ToString());
  tsdf::RaycastOptions ro;
  ro.max_depth_m = max_depth;
  ro.compute_color = false;

  Source rendered{"render", {}}, cast{"raycast", {}}, noisy{"raycast-noisy", {}};
  std::mt19937 rng(uint32_t(seed) * 7919u + 1u);
  std::normal_distribution<float> noise(0.0f, 0.01f);
  std::vector<double> to_u16_ms;
  for (int k = 0; k < keyframes; ++k) {
    const SE3& T = (*poses)[size_t(k * every)];
    const render::RenderedFrame f = renderer.Render(T);
    rendered.frames.push_back(service::DepthToU16(f.depth, scale));
    DepthMap noisy_depth = f.depth;
    for (size_t i = 0; i < noisy_depth.size(); ++i) {
      if (IsValidDepth(noisy_depth.data()[i])) noisy_depth.data()[i] *= 1.0f + noise(rng);
    }
    if (auto s = (*map)->Integrate(f.depth, &f.rgb, camera, T); !s.ok()) return Fail(s.status().ToString());
    if (auto s = (*noisy_map)->Integrate(noisy_depth, &f.rgb, camera, T); !s.ok()) return Fail(s.status().ToString());
    for (auto* m : {&*map, &*noisy_map}) {
      auto c = (*m)->Raycast(camera, T, ro);
      if (!c.ok()) return Fail(c.status().ToString());
      const auto t0 = Clock::now();
      ImageU16 u16 = service::DepthToU16(c->depth, scale);
      to_u16_ms.push_back(MsSince(t0));
      (m == &*map ? cast : noisy).frames.push_back(std::move(u16));
    }
  }
  for (Source* s : {&rendered, &cast, &noisy}) {
    size_t valid = 0, total = 0;
    for (const auto& f : s->frames) {
      total += f.size();
      for (size_t i = 0; i < f.size(); ++i) valid += f.data()[i] != 0;
    }
    s->valid_share = double(valid) / double(std::max<size_t>(1, total));
  }
  std::printf("tandem_bench_depth_png: seed %llu, %d keyframes %dx%d (every %d frames), scale %.0f/m, %d repeats, "
              "libpng %s, zlib %s; DepthToU16 %.2f ms per frame (median)\n",
              (unsigned long long)seed, keyframes, camera.width, camera.height, every, scale, repeats,
              PNG_LIBPNG_VER_STRING, ZLIB_VERSION, Median(to_u16_ms));

  std::vector<Setting> settings;
  const std::vector<int> filters = {-1, PNG_FILTER_NONE, PNG_FILTER_SUB, PNG_FILTER_UP, PNG_FILTER_AVG,
                                    PNG_FILTER_PAETH, PNG_FILTER_SUB | PNG_FILTER_UP};
  const std::vector<int> strategies = {-1, Z_DEFAULT_STRATEGY, Z_FILTERED, Z_RLE};
  if (quick) {
    for (int f : filters) settings.push_back({f, 3, -1});
    for (int l : {1, 2, 3}) {
      for (int st : strategies) settings.push_back({PNG_FILTER_UP, l, st});
    }
  } else {
    for (int f : filters) {
      for (int l : {1, 2, 3}) {
        for (int st : strategies) settings.push_back({f, l, st});
      }
    }
    settings.push_back({PNG_FILTER_UP, 1, Z_HUFFMAN_ONLY});
    settings.push_back({PNG_FILTER_SUB, 1, Z_HUFFMAN_ONLY});
    settings.push_back({PNG_FILTER_UP, 6, -1});
    settings.push_back({-1, 6, -1});
    settings.push_back({PNG_FILTER_NONE, 0, -1});
  }

  for (const Source* src : {&rendered, &cast, &noisy}) {
    std::printf("\n%s: %zu frames, %.1f %% of the pixels valid\n", src->name.c_str(), src->frames.size(),
                100.0 * src->valid_share);
    std::printf("  %-14s %5s %-11s %10s %10s %10s %9s %9s\n", "filter", "level", "strategy", "encode ms", "decode ms",
                "KiB", "enc vs svc", "KiB vs svc");
    Row svc;
    if (!Measure(*src, repeats,
                 [](const ImageU16& f, std::string* out) {
                   auto png = service::EncodePng16(f);
                   if (!png.ok()) return false;
                   *out = std::move(*png);
                   return true;
                 },
                 &svc)) {
      return Fail("EncodePng16 failed");
    }
    std::printf("  %-32s %10.2f %10.2f %10.1f %8.2fx %8.2fx\n", "service EncodePng16 (as built)", svc.encode_ms,
                svc.decode_ms, svc.kib, 1.0, 1.0);
    for (const Setting& s : settings) {
      Row row;
      if (!Measure(*src, repeats, [&](const ImageU16& f, std::string* out) { return Encode(f, s, out); }, &row)) {
        return Fail(std::string("encoding failed with filter ") + FilterName(s.filters));
      }
      std::printf("  %-14s %5d %-11s %10.2f %10.2f %10.1f %8.2fx %8.2fx\n", FilterName(s.filters), s.level,
                  StrategyName(s.strategy), row.encode_ms, row.decode_ms, row.kib, row.encode_ms / svc.encode_ms,
                  row.kib / svc.kib);
    }
  }
  std::printf("(one thread; medians per frame over frames x repeats; KiB = mean per frame; every image decoded back "
              "exactly; \"default\" strategy = libpng's: Z_FILTERED when a filter other than NONE may be used)\n");
  return 0;
}
