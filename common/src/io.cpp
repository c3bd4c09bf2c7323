#include "tandem/common/io.h"

#include <ftw.h>
#include <png.h>
#include <sys/stat.h>
#include <unistd.h>

#include <array>
#include <cerrno>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <fstream>
#include <memory>
#include <sstream>

namespace tandem {
namespace {

struct FileCloser {
  void operator()(FILE* f) const {
    if (f) std::fclose(f);
  }
};
using FilePtr = std::unique_ptr<FILE, FileCloser>;

// A decoded PNG: width x height x channels samples of 8 or 16 bits.
struct RawPng {
  int width = 0, height = 0, channels = 0, bit_depth = 0;
  std::vector<uint8_t> bytes;  // rows packed; 16-bit samples already in host order
};

void PngErrorFn(png_structp png, png_const_charp msg) {
  auto* out = static_cast<std::string*>(png_get_error_ptr(png));
  if (out) *out = msg;
  png_longjmp(png, 1);
}
void PngWarningFn(png_structp, png_const_charp) {}

StatusOr<RawPng> DecodePng(const std::string& path) {
  FilePtr f(std::fopen(path.c_str(), "rb"));
  if (!f) return NotFound("cannot open '" + path + "': " + std::strerror(errno));
  uint8_t sig[8];
  if (std::fread(sig, 1, 8, f.get()) != 8 || png_sig_cmp(sig, 0, 8) != 0) {
    return DataLoss("'" + path + "' is not a PNG file");
  }
  std::string err;
  png_structp png = png_create_read_struct(PNG_LIBPNG_VER_STRING, &err, PngErrorFn, PngWarningFn);
  png_infop info = png ? png_create_info_struct(png) : nullptr;
  if (!png || !info) {
    png_destroy_read_struct(&png, &info, nullptr);
    return Internal("libpng could not be initialised");
  }
  RawPng out;
  std::vector<png_bytep> rows;
  if (setjmp(png_jmpbuf(png))) {
    png_destroy_read_struct(&png, &info, nullptr);
    return DataLoss("corrupt PNG '" + path + "': " + err);
  }
  png_init_io(png, f.get());
  png_set_sig_bytes(png, 8);
  png_read_info(png, info);
  const int color_type = png_get_color_type(png, info);
  const int bit_depth = png_get_bit_depth(png, info);
  if (color_type == PNG_COLOR_TYPE_PALETTE) png_set_palette_to_rgb(png);
  if (color_type == PNG_COLOR_TYPE_GRAY && bit_depth < 8) png_set_expand_gray_1_2_4_to_8(png);
  if (png_get_valid(png, info, PNG_INFO_tRNS)) png_set_tRNS_to_alpha(png);
  if (bit_depth == 16) png_set_swap(png);  // PNG is big-endian; we want host order (x86)
  png_read_update_info(png, info);
  out.width = static_cast<int>(png_get_image_width(png, info));
  out.height = static_cast<int>(png_get_image_height(png, info));
  out.channels = png_get_channels(png, info);
  out.bit_depth = png_get_bit_depth(png, info);
  const size_t rowbytes = png_get_rowbytes(png, info);
  out.bytes.resize(rowbytes * out.height);
  rows.resize(out.height);
  for (int y = 0; y < out.height; ++y) rows[y] = out.bytes.data() + rowbytes * y;
  png_read_image(png, rows.data());
  png_read_end(png, nullptr);
  png_destroy_read_struct(&png, &info, nullptr);
  return out;
}

Status EncodePng(const std::string& path, int width, int height, int color_type, int bit_depth,
                 const uint8_t* data, size_t rowbytes) {
  if (width <= 0 || height <= 0) return InvalidArgument("cannot write an empty image to '" + path + "'");
  FilePtr f(std::fopen(path.c_str(), "wb"));
  if (!f) return NotFound("cannot create '" + path + "': " + std::strerror(errno));
  std::string err;
  png_structp png = png_create_write_struct(PNG_LIBPNG_VER_STRING, &err, PngErrorFn, PngWarningFn);
  png_infop info = png ? png_create_info_struct(png) : nullptr;
  if (!png || !info) {
    png_destroy_write_struct(&png, &info);
    return Internal("libpng could not be initialised");
  }
  std::vector<png_bytep> rows(height);
  if (setjmp(png_jmpbuf(png))) {
    png_destroy_write_struct(&png, &info);
    return Internal("writing PNG '" + path + "' failed: " + err);
  }
  png_init_io(png, f.get());
  // Fast compression: depth and image sequences are written in bulk.
  png_set_compression_level(png, 1);
  png_set_IHDR(png, info, width, height, bit_depth, color_type, PNG_INTERLACE_NONE, PNG_COMPRESSION_TYPE_DEFAULT,
               PNG_FILTER_TYPE_DEFAULT);
  png_write_info(png, info);
  if (bit_depth == 16) png_set_swap(png);
  for (int y = 0; y < height; ++y) rows[y] = const_cast<png_bytep>(data + rowbytes * y);
  png_write_image(png, rows.data());
  png_write_end(png, nullptr);
  png_destroy_write_struct(&png, &info);
  if (std::fflush(f.get()) != 0) return Internal("writing '" + path + "' failed: " + std::strerror(errno));
  return Status::Ok();
}

}  // namespace

StatusOr<ImageU8> ReadPngGray(const std::string& path) {
  TANDEM_ASSIGN_OR_RETURN(RawPng raw, DecodePng(path));
  if (raw.bit_depth != 8) return InvalidArgument("'" + path + "' is a 16-bit PNG; expected 8-bit");
  ImageU8 img(raw.width, raw.height);
  const int c = raw.channels;
  for (size_t i = 0; i < img.size(); ++i) {
    const uint8_t* p = raw.bytes.data() + i * c;
    img.data()[i] = c >= 3 ? static_cast<uint8_t>(0.299f * p[0] + 0.587f * p[1] + 0.114f * p[2] + 0.5f) : p[0];
  }
  return img;
}

StatusOr<ImageRgb> ReadPngRgb(const std::string& path) {
  TANDEM_ASSIGN_OR_RETURN(RawPng raw, DecodePng(path));
  if (raw.bit_depth != 8) return InvalidArgument("'" + path + "' is a 16-bit PNG; expected 8-bit");
  ImageRgb img(raw.width, raw.height);
  const int c = raw.channels;
  for (size_t i = 0; i < img.size(); ++i) {
    const uint8_t* p = raw.bytes.data() + i * c;
    img.data()[i] = c >= 3 ? Rgb8{p[0], p[1], p[2]} : Rgb8{p[0], p[0], p[0]};
  }
  return img;
}

StatusOr<ImageU16> ReadPng16(const std::string& path) {
  TANDEM_ASSIGN_OR_RETURN(RawPng raw, DecodePng(path));
  if (raw.bit_depth != 16 || raw.channels != 1) {
    return InvalidArgument("'" + path + "' is not a single-channel 16-bit PNG (has " + std::to_string(raw.channels) +
                           " channel(s) of " + std::to_string(raw.bit_depth) + " bits)");
  }
  ImageU16 img(raw.width, raw.height);
  std::memcpy(img.data(), raw.bytes.data(), img.size() * 2);
  return img;
}

Status WritePng(const std::string& path, const ImageU8& gray) {
  return EncodePng(path, gray.width(), gray.height(), PNG_COLOR_TYPE_GRAY, 8, gray.data(), gray.width());
}

Status WritePng(const std::string& path, const ImageRgb& rgb) {
  static_assert(sizeof(Rgb8) == 3, "Rgb8 must be packed");
  return EncodePng(path, rgb.width(), rgb.height(), PNG_COLOR_TYPE_RGB, 8,
                   reinterpret_cast<const uint8_t*>(rgb.data()), size_t(rgb.width()) * 3);
}

Status WritePng(const std::string& path, const ImageU16& img) {
  return EncodePng(path, img.width(), img.height(), PNG_COLOR_TYPE_GRAY, 16,
                   reinterpret_cast<const uint8_t*>(img.data()), size_t(img.width()) * 2);
}

StatusOr<DepthMap> ReadDepthPng(const std::string& path, double scale) {
  if (!(scale > 0)) return InvalidArgument("depth scale must be positive, got " + std::to_string(scale));
  TANDEM_ASSIGN_OR_RETURN(ImageU16 raw, ReadPng16(path));
  DepthMap depth(raw.width(), raw.height());
  const float inv = static_cast<float>(1.0 / scale);
  for (size_t i = 0; i < raw.size(); ++i) depth.data()[i] = raw.data()[i] * inv;
  return depth;
}

Status WriteDepthPng(const std::string& path, const DepthMap& depth, double scale, size_t* num_clipped) {
  if (!(scale > 0)) return InvalidArgument("depth scale must be positive, got " + std::to_string(scale));
  ImageU16 raw(depth.width(), depth.height(), 0);
  size_t clipped = 0;
  for (size_t i = 0; i < depth.size(); ++i) {
    const float d = depth.data()[i];
    if (!IsValidDepth(d)) continue;
    const double v = std::round(d * scale);
    if (v > 65535.0 || v < 1.0) {
      ++clipped;
      continue;
    }
    raw.data()[i] = static_cast<uint16_t>(v);
  }
  if (num_clipped) *num_clipped = clipped;
  return WritePng(path, raw);
}

StatusOr<Trajectory> ReadTumTrajectory(const std::string& path) {
  std::ifstream in(path);
  if (!in) return NotFound("cannot open trajectory '" + path + "'");
  Trajectory traj;
  std::string line;
  int line_no = 0;
  while (std::getline(in, line)) {
    ++line_no;
    for (char& c : line) {
      if (c == ',' || c == '\t' || c == '\r') c = ' ';
    }
    const size_t first = line.find_first_not_of(' ');
    if (first == std::string::npos || line[first] == '#') continue;
    std::istringstream ss(line);
    double v[8];
    int n = 0;
    while (n < 8 && ss >> v[n]) ++n;
    std::string rest;
    if (n != 8 || (ss >> rest)) {
      return DataLoss(path + ":" + std::to_string(line_no) +
                      ": expected 8 numbers 'timestamp tx ty tz qx qy qz qw', got '" + line + "'");
    }
    bool finite = true;
    for (double x : v) finite = finite && std::isfinite(x);
    const Eigen::Quaterniond q(v[7], v[4], v[5], v[6]);
    if (!finite || std::abs(q.norm() - 1.0) > 1e-2) {
      return DataLoss(path + ":" + std::to_string(line_no) + ": non-finite value or non-unit quaternion (|q| = " +
                      std::to_string(q.norm()) + ")");
    }
    traj.push_back({v[0], SE3(q, Vec3(v[1], v[2], v[3]))});
  }
  if (in.bad()) return DataLoss("error reading '" + path + "'");
  return traj;
}

Status WriteTumTrajectory(const std::string& path, const Trajectory& trajectory) {
  std::ofstream out(path);
  if (!out) return NotFound("cannot create '" + path + "'");
  out << "# timestamp tx ty tz qx qy qz qw (T_world_cam)\n";
  char buf[256];
  for (const StampedPose& p : trajectory) {
    const Eigen::Quaterniond& q = p.T_world_cam.quaternion();
    const Vec3& t = p.T_world_cam.translation();
    std::snprintf(buf, sizeof(buf), "%.9f %.9f %.9f %.9f %.9f %.9f %.9f %.9f\n", p.timestamp, t.x(), t.y(), t.z(), q.x(),
                  q.y(), q.z(), q.w());
    out << buf;
  }
  out.flush();
  if (!out) return Internal("writing '" + path + "' failed");
  return Status::Ok();
}

uint32_t Crc32(const void* data, size_t size, uint32_t crc) {
  static const auto table = [] {
    std::array<uint32_t, 256> t{};
    for (uint32_t i = 0; i < 256; ++i) {
      uint32_t c = i;
      for (int k = 0; k < 8; ++k) c = (c & 1) ? 0xEDB88320u ^ (c >> 1) : c >> 1;
      t[i] = c;
    }
    return t;
  }();
  const auto* p = static_cast<const uint8_t*>(data);
  crc = ~crc;
  for (size_t i = 0; i < size; ++i) crc = table[(crc ^ p[i]) & 0xFF] ^ (crc >> 8);
  return ~crc;
}

StatusOr<std::string> ReadFile(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) return NotFound("cannot open '" + path + "'");
  std::ostringstream ss;
  ss << in.rdbuf();
  if (in.bad()) return DataLoss("error reading '" + path + "'");
  return ss.str();
}

Status WriteFile(const std::string& path, const std::string& contents) {
  std::ofstream out(path, std::ios::binary | std::ios::trunc);
  if (!out) return NotFound("cannot create '" + path + "'");
  out.write(contents.data(), static_cast<std::streamsize>(contents.size()));
  out.flush();
  if (!out) return Internal("writing '" + path + "' failed");
  return Status::Ok();
}

namespace {
int RemoveEntry(const char* path, const struct stat*, int type, struct FTW*) {
  // Directories come after their contents (FTW_DEPTH).
  const int rc = (type == FTW_DP) ? ::rmdir(path) : ::unlink(path);
  return rc == 0 || errno == ENOENT ? 0 : errno;
}
}  // namespace

Status RemoveTree(const std::string& path) {
  if (path.empty()) return InvalidArgument("RemoveTree: empty path");
  // A file or a link is one entry of the walk; nothing there is Ok.
  const int rc = ::nftw(path.c_str(), RemoveEntry, 16, FTW_DEPTH | FTW_PHYS);
  if (rc == 0 || (rc < 0 && errno == ENOENT)) return Status::Ok();
  return Internal("cannot remove " + path + ": " + std::strerror(rc > 0 ? rc : errno));
}

}  // namespace tandem
