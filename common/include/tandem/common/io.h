// Image, depth-map and trajectory files.
//
// 16-bit depth PNGs store round(depth_m * scale) (TUM/ICL-NUIM use scale
// 5000: 0.2 mm steps, at most 13.1 m); 0 means no depth.
#pragma once

#include <cstdint>
#include <string>
#include <vector>

#include "tandem/common/geometry.h"
#include "tandem/common/image.h"
#include "tandem/common/status.h"

namespace tandem {

/// Reads an 8-bit PNG as grey (colour is converted to luma).
StatusOr<ImageU8> ReadPngGray(const std::string& path);
/// Reads an 8-bit PNG as RGB (grey is replicated).
StatusOr<ImageRgb> ReadPngRgb(const std::string& path);
/// Reads a 16-bit single-channel PNG.
StatusOr<ImageU16> ReadPng16(const std::string& path);

Status WritePng(const std::string& path, const ImageU8& gray);
Status WritePng(const std::string& path, const ImageRgb& rgb);
Status WritePng(const std::string& path, const ImageU16& img);

/// Depth PNG <-> metres. Values that do not fit 16 bits at this scale are
/// written as 0 (no depth); `num_clipped`, if given, counts them.
StatusOr<DepthMap> ReadDepthPng(const std::string& path, double scale);
Status WriteDepthPng(const std::string& path, const DepthMap& depth, double scale, size_t* num_clipped = nullptr);

/// One camera pose with its time stamp (seconds).
struct StampedPose {
  double timestamp = 0.0;
  SE3 T_world_cam;
};
using Trajectory = std::vector<StampedPose>;

/// TUM format: "timestamp tx ty tz qx qy qz qw" per line; '#' starts a
/// comment; commas are accepted as separators. Errors name the file and line.
StatusOr<Trajectory> ReadTumTrajectory(const std::string& path);
/// Writes with 9 decimals for the time stamp and translation.
Status WriteTumTrajectory(const std::string& path, const Trajectory& trajectory);

/// CRC-32 (IEEE 802.3, as zlib and PNG) of a byte range; pass the previous
/// result as `crc` to continue over several ranges.
uint32_t Crc32(const void* data, size_t size, uint32_t crc = 0);

/// Whole file into a string / string into a file (created or truncated).
StatusOr<std::string> ReadFile(const std::string& path);
Status WriteFile(const std::string& path, const std::string& contents);

/// Removes a file or a directory tree (nothing to remove is Ok); symbolic
/// links are removed, never followed. Use this, not std::filesystem::
/// remove_all, in code that links PyTorch's LibTorch: its libtorch.so
/// exports a copy of remove_all whose call into libstdc++ resolves to
/// address 0, and the dynamic linker may bind ours to it (the service
/// crashed on every session removal on the GPU host).
Status RemoveTree(const std::string& path);

}  // namespace tandem
