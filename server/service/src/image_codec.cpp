#include "tandem/service/image_codec.h"

#include <csetjmp>
#include <cstdio>
#include <cstring>
#include <cmath>

#include <jpeglib.h>
#include <png.h>

namespace tandem::service {
namespace {

// ---- JPEG ----
struct JpegError {
  jpeg_error_mgr mgr;
  std::jmp_buf jump;
  char message[JMSG_LENGTH_MAX];
};

void JpegErrorExit(j_common_ptr cinfo) {
  auto* err = reinterpret_cast<JpegError*>(cinfo->err);
  (*cinfo->err->format_message)(cinfo, err->message);
  std::longjmp(err->jump, 1);
}
void JpegSilence(j_common_ptr, int) {}

// Decodes into `out` (allocated here after the header is checked). Returns
// an empty string on success, else the error.
std::string DecodeJpegInto(const std::string& bytes, ImageRgb* out, bool* was_gray) {
  jpeg_decompress_struct cinfo;
  JpegError err;
  cinfo.err = jpeg_std_error(&err.mgr);
  err.mgr.error_exit = JpegErrorExit;
  err.mgr.emit_message = JpegSilence;
  err.message[0] = 0;
  if (setjmp(err.jump)) {
    jpeg_destroy_decompress(&cinfo);
    return std::string("JPEG: ") + err.message;
  }
  jpeg_create_decompress(&cinfo);
  jpeg_mem_src(&cinfo, reinterpret_cast<const unsigned char*>(bytes.data()), static_cast<unsigned long>(bytes.size()));
  if (jpeg_read_header(&cinfo, TRUE) != JPEG_HEADER_OK) {
    jpeg_destroy_decompress(&cinfo);
    return "JPEG: no image header";
  }
  if (cinfo.image_width == 0 || cinfo.image_height == 0 || cinfo.image_width > unsigned(kMaxImageSide) ||
      cinfo.image_height > unsigned(kMaxImageSide)) {
    jpeg_destroy_decompress(&cinfo);
    return "JPEG: image size " + std::to_string(cinfo.image_width) + "x" + std::to_string(cinfo.image_height) +
           " is outside 1.." + std::to_string(kMaxImageSide);
  }
  *was_gray = cinfo.num_components == 1;
  cinfo.out_color_space = JCS_RGB;
  jpeg_start_decompress(&cinfo);
  *out = ImageRgb(int(cinfo.output_width), int(cinfo.output_height));
  static_assert(sizeof(Rgb8) == 3, "Rgb8 must be packed");
  while (cinfo.output_scanline < cinfo.output_height) {
    JSAMPROW row = reinterpret_cast<JSAMPROW>(out->row(int(cinfo.output_scanline)));
    jpeg_read_scanlines(&cinfo, &row, 1);
  }
  jpeg_finish_decompress(&cinfo);
  jpeg_destroy_decompress(&cinfo);
  return "";
}

// ---- PNG ----
struct PngReader {
  const std::string* bytes;
  size_t pos = 0;
};
void PngRead(png_structp png, png_bytep data, png_size_t length) {
  auto* r = static_cast<PngReader*>(png_get_io_ptr(png));
  if (r->pos + length > r->bytes->size()) png_error(png, "truncated data");
  std::memcpy(data, r->bytes->data() + r->pos, length);
  r->pos += length;
}
void PngWrite(png_structp png, png_bytep data, png_size_t length) {
  static_cast<std::string*>(png_get_io_ptr(png))->append(reinterpret_cast<const char*>(data), length);
}
void PngFlush(png_structp) {}
void PngErrorFn(png_structp png, png_const_charp msg) {
  auto* text = static_cast<std::string*>(png_get_error_ptr(png));
  *text = msg;
  png_longjmp(png, 1);
}
void PngWarnFn(png_structp, png_const_charp) {}

// Reads a PNG as 8-bit RGB (`want16` false) or 16-bit grey (`want16` true).
std::string DecodePngInto(const std::string& bytes, bool want16, ImageRgb* rgb, ImageU16* u16, bool* was_gray) {
  if (bytes.size() < 8 || png_sig_cmp(reinterpret_cast<png_const_bytep>(bytes.data()), 0, 8) != 0) {
    return "PNG: not a PNG file (bad signature)";
  }
  std::string error;
  png_structp png = png_create_read_struct(PNG_LIBPNG_VER_STRING, &error, PngErrorFn, PngWarnFn);
  if (png == nullptr) return "PNG: out of memory";
  png_infop info = png_create_info_struct(png);
  PngReader reader{&bytes};
  std::vector<png_bytep> rows;
  if (setjmp(png_jmpbuf(png))) {
    png_destroy_read_struct(&png, &info, nullptr);
    return "PNG: " + error;
  }
  png_set_read_fn(png, &reader, PngRead);
  png_set_user_limits(png, kMaxImageSide, kMaxImageSide);
  png_read_info(png, info);
  const png_uint_32 w = png_get_image_width(png, info), h = png_get_image_height(png, info);
  const int depth = png_get_bit_depth(png, info);
  const int color = png_get_color_type(png, info);
  if (want16) {
    if (depth != 16 || color != PNG_COLOR_TYPE_GRAY) {
      png_destroy_read_struct(&png, &info, nullptr);
      return "PNG: depth must be a 16-bit single-channel PNG (got " + std::to_string(depth) + "-bit, colour type " +
             std::to_string(color) + ")";
    }
    png_set_swap(png);  // PNG stores 16-bit big-endian
    *u16 = ImageU16(int(w), int(h));
    rows.resize(h);
    for (png_uint_32 y = 0; y < h; ++y) rows[y] = reinterpret_cast<png_bytep>(u16->row(int(y)));
  } else {
    if (depth == 16) png_set_strip_16(png);
    if (color == PNG_COLOR_TYPE_PALETTE) png_set_palette_to_rgb(png);
    if (color == PNG_COLOR_TYPE_GRAY && depth < 8) png_set_expand_gray_1_2_4_to_8(png);
    if (color == PNG_COLOR_TYPE_GRAY || color == PNG_COLOR_TYPE_GRAY_ALPHA) png_set_gray_to_rgb(png);
    if (color & PNG_COLOR_MASK_ALPHA) png_set_strip_alpha(png);
    png_set_strip_alpha(png);
    *was_gray = (color & PNG_COLOR_MASK_COLOR) == 0;
    png_read_update_info(png, info);
    if (png_get_rowbytes(png, info) != size_t(w) * 3) {
      png_destroy_read_struct(&png, &info, nullptr);
      return "PNG: unsupported pixel format";
    }
    *rgb = ImageRgb(int(w), int(h));
    rows.resize(h);
    for (png_uint_32 y = 0; y < h; ++y) rows[y] = reinterpret_cast<png_bytep>(rgb->row(int(y)));
  }
  png_read_image(png, rows.data());
  png_read_end(png, nullptr);
  png_destroy_read_struct(&png, &info, nullptr);
  return "";
}

std::string EncodePngRaw(const void* pixels, int width, int height, int channels, int bit_depth, std::string* out) {
  std::string error;
  png_structp png = png_create_write_struct(PNG_LIBPNG_VER_STRING, &error, PngErrorFn, PngWarnFn);
  if (png == nullptr) return "PNG: out of memory";
  png_infop info = png_create_info_struct(png);
  std::vector<png_bytep> rows(static_cast<size_t>(height));
  if (setjmp(png_jmpbuf(png))) {
    png_destroy_write_struct(&png, &info);
    return "PNG: " + error;
  }
  png_set_write_fn(png, out, PngWrite, PngFlush);
  if (bit_depth == 16) {
    // Depth (the server's rendered depth per window, the client's sensor
    // depth): the UP filter alone at zlib level 1 (libpng's strategy, which
    // at levels 1-3 codes the same as Z_DEFAULT). tandem_bench_depth_png,
    // 640x480 ray-cast depth, one core of a 2-core EPYC: 16.1 -> 6.3 ms and
    // 214 -> 237 KiB (+11 %); from noisy depth 23.4 -> 12.2 ms, +5 %; clean
    // rendered depth 11.2 -> 4.3 ms, +27 %. Still a standard PNG.
    png_set_compression_level(png, 1);
    png_set_filter(png, PNG_FILTER_TYPE_BASE, PNG_FILTER_UP);
  } else {
    png_set_compression_level(png, 3);  // fast: the wire favours latency over bytes (8-bit: not on a per-window path)
  }
  png_set_IHDR(png, info, png_uint_32(width), png_uint_32(height), bit_depth,
               channels == 1 ? PNG_COLOR_TYPE_GRAY : PNG_COLOR_TYPE_RGB, PNG_INTERLACE_NONE,
               PNG_COMPRESSION_TYPE_DEFAULT, PNG_FILTER_TYPE_DEFAULT);
  png_write_info(png, info);
  if (bit_depth == 16) png_set_swap(png);
  const size_t stride = size_t(width) * channels * (bit_depth / 8);
  for (int y = 0; y < height; ++y) {
    rows[size_t(y)] = const_cast<png_bytep>(static_cast<const png_byte*>(pixels) + stride * size_t(y));
  }
  png_write_image(png, rows.data());
  png_write_end(png, nullptr);
  png_destroy_write_struct(&png, &info);
  return "";
}

Status CheckSize(int w, int h) {
  if (w <= 0 || h <= 0 || w > kMaxImageSide || h > kMaxImageSide) {
    return InvalidArgument("image size " + std::to_string(w) + "x" + std::to_string(h) + " is out of range");
  }
  return Status::Ok();
}

}  // namespace

StatusOr<ImageRgb> DecodeImage(const std::string& bytes, ImageCodec codec, bool* was_gray) {
  if (bytes.empty()) return InvalidArgument("image data is empty");
  ImageRgb rgb;
  ImageU16 unused;
  bool gray = false;
  const std::string error = codec == ImageCodec::kJpeg ? DecodeJpegInto(bytes, &rgb, &gray)
                                                       : DecodePngInto(bytes, false, &rgb, &unused, &gray);
  if (!error.empty()) return InvalidArgument("cannot decode image: " + error);
  if (was_gray) *was_gray = gray;
  return rgb;
}

StatusOr<ImageU16> DecodePng16(const std::string& bytes) {
  if (bytes.empty()) return InvalidArgument("depth PNG data is empty");
  ImageRgb unused;
  ImageU16 out;
  bool gray = false;
  const std::string error = DecodePngInto(bytes, true, &unused, &out, &gray);
  if (!error.empty()) return InvalidArgument("cannot decode depth: " + error);
  return out;
}

StatusOr<std::string> EncodePng(const ImageRgb& rgb) {
  TANDEM_RETURN_IF_ERROR(CheckSize(rgb.width(), rgb.height()));
  std::string out;
  const std::string error = EncodePngRaw(rgb.data(), rgb.width(), rgb.height(), 3, 8, &out);
  if (!error.empty()) return Internal(error);
  return out;
}

StatusOr<std::string> EncodePng(const ImageU8& gray) {
  TANDEM_RETURN_IF_ERROR(CheckSize(gray.width(), gray.height()));
  std::string out;
  const std::string error = EncodePngRaw(gray.data(), gray.width(), gray.height(), 1, 8, &out);
  if (!error.empty()) return Internal(error);
  return out;
}

StatusOr<std::string> EncodePng16(const ImageU16& image) {
  TANDEM_RETURN_IF_ERROR(CheckSize(image.width(), image.height()));
  std::string out;
  const std::string error = EncodePngRaw(image.data(), image.width(), image.height(), 1, 16, &out);
  if (!error.empty()) return Internal(error);
  return out;
}

StatusOr<std::string> EncodeJpeg(const ImageRgb& rgb, int quality) {
  TANDEM_RETURN_IF_ERROR(CheckSize(rgb.width(), rgb.height()));
  if (quality < 1 || quality > 100) return InvalidArgument("JPEG quality must be in [1, 100]");
  jpeg_compress_struct cinfo;
  JpegError err;
  cinfo.err = jpeg_std_error(&err.mgr);
  err.mgr.error_exit = JpegErrorExit;
  err.mgr.emit_message = JpegSilence;
  unsigned char* buffer = nullptr;
  unsigned long size = 0;
  if (setjmp(err.jump)) {
    jpeg_destroy_compress(&cinfo);
    std::free(buffer);
    return Internal(std::string("JPEG: ") + err.message);
  }
  jpeg_create_compress(&cinfo);
  jpeg_mem_dest(&cinfo, &buffer, &size);
  cinfo.image_width = JDIMENSION(rgb.width());
  cinfo.image_height = JDIMENSION(rgb.height());
  cinfo.input_components = 3;
  cinfo.in_color_space = JCS_RGB;
  jpeg_set_defaults(&cinfo);
  jpeg_set_quality(&cinfo, quality, TRUE);
  jpeg_start_compress(&cinfo, TRUE);
  while (cinfo.next_scanline < cinfo.image_height) {
    JSAMPROW row = const_cast<JSAMPROW>(reinterpret_cast<const JSAMPLE*>(rgb.row(int(cinfo.next_scanline))));
    jpeg_write_scanlines(&cinfo, &row, 1);
  }
  jpeg_finish_compress(&cinfo);
  std::string out(reinterpret_cast<const char*>(buffer), size);
  jpeg_destroy_compress(&cinfo);
  std::free(buffer);
  return out;
}

ImageU16 DepthToU16(const DepthMap& depth, double scale) {
  ImageU16 out(depth.width(), depth.height(), 0);
  for (size_t i = 0; i < depth.size(); ++i) {
    const float d = depth.data()[i];
    if (!IsValidDepth(d)) continue;
    const double v = std::round(double(d) * scale);
    if (v >= 1.0 && v <= 65535.0) out.data()[i] = static_cast<uint16_t>(v);
  }
  return out;
}

DepthMap U16ToDepth(const ImageU16& image, double scale) {
  DepthMap out(image.width(), image.height(), 0.0f);
  for (size_t i = 0; i < image.size(); ++i) out.data()[i] = image.data()[i] ? float(image.data()[i] / scale) : 0.0f;
  return out;
}

}  // namespace tandem::service
