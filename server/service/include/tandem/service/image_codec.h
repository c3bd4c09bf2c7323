// In-memory JPEG / PNG coding for the wire (libjpeg-turbo, libpng; no
// OpenCV). Decoders validate sizes before allocating and turn every libjpeg /
// libpng error into a Status (they never abort or exit the process).
#pragma once

#include <string>

#include "tandem/common/image.h"
#include "tandem/common/status.h"

namespace tandem::service {

enum class ImageCodec { kJpeg, kPng };

/// Largest decoded width or height accepted (guards against decompression bombs).
constexpr int kMaxImageSide = 8192;

/// Decodes an 8-bit grey or colour JPEG/PNG to RGB (grey is replicated).
/// `*was_gray`, if given, tells whether the source had one channel.
StatusOr<ImageRgb> DecodeImage(const std::string& bytes, ImageCodec codec, bool* was_gray = nullptr);
/// Decodes a 16-bit single-channel PNG (no gamma or other conversion).
StatusOr<ImageU16> DecodePng16(const std::string& bytes);

StatusOr<std::string> EncodePng(const ImageRgb& rgb);
StatusOr<std::string> EncodePng(const ImageU8& gray);
StatusOr<std::string> EncodePng16(const ImageU16& image);
/// quality in [1, 100].
StatusOr<std::string> EncodeJpeg(const ImageRgb& rgb, int quality = 90);

/// z-depth <-> 16-bit: value = round(depth * scale); 0 = no depth; depth that
/// does not fit 16 bits becomes 0.
ImageU16 DepthToU16(const DepthMap& depth, double scale);
DepthMap U16ToDepth(const ImageU16& image, double scale);

}  // namespace tandem::service
