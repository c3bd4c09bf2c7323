// Images, image pyramids and depth maps as plain row-major buffers.
//
// Depth convention used everywhere in the project: a DepthMap holds metric
// (or VO-scale) z-depth along the camera's optical axis, in metres; a value
// of 0 (or any non-finite or negative value) means "no depth".
#pragma once

#include <algorithm>
#include <cstdint>
#include <cmath>
#include <vector>

namespace tandem {

struct Rgb8 {
  uint8_t r = 0, g = 0, b = 0;
};

template <typename T>
class Image {
 public:
  Image() = default;
  Image(int width, int height, T fill = T{}) : width_(width), height_(height), data_(size_t(width) * height, fill) {}

  int width() const { return width_; }
  int height() const { return height_; }
  bool empty() const { return data_.empty(); }
  size_t size() const { return data_.size(); }

  T& operator()(int x, int y) { return data_[size_t(y) * width_ + x]; }
  const T& operator()(int x, int y) const { return data_[size_t(y) * width_ + x]; }
  T* row(int y) { return data_.data() + size_t(y) * width_; }
  const T* row(int y) const { return data_.data() + size_t(y) * width_; }
  T* data() { return data_.data(); }
  const T* data() const { return data_.data(); }
  std::vector<T>& pixels() { return data_; }
  const std::vector<T>& pixels() const { return data_; }

  bool inside(int x, int y) const { return x >= 0 && y >= 0 && x < width_ && y < height_; }
  void fill(const T& v) { std::fill(data_.begin(), data_.end(), v); }

 private:
  int width_ = 0;
  int height_ = 0;
  std::vector<T> data_;
};

using ImageU8 = Image<uint8_t>;
using ImageU16 = Image<uint16_t>;
using ImageF = Image<float>;
using ImageRgb = Image<Rgb8>;
using DepthMap = Image<float>;

inline bool IsValidDepth(float d) { return std::isfinite(d) && d > 0.0f; }

/// Luma (ITU-R BT.601) of an RGB image, as float in [0, 255].
ImageF ToGray(const ImageRgb& rgb);
ImageF ToFloat(const ImageU8& gray);
/// Rounds and clamps to [0, 255].
ImageU8 ToU8(const ImageF& gray);

/// Bilinear sample at (x, y) in pixel coordinates (pixel centres at integers);
/// the caller guarantees 0 <= x <= w-1, 0 <= y <= h-1.
float SampleBilinear(const ImageF& img, float x, float y);

/// Halves an image by averaging 2x2 blocks (odd last row/column dropped).
ImageF Downsample2x(const ImageF& img);
/// Halves a depth map: each output pixel is the mean of the valid inputs of
/// its 2x2 block, or 0 when none is valid (no mixing of valid and invalid).
DepthMap DownsampleDepth2x(const DepthMap& depth);

/// Level 0 is the input; level i has size floor(w / 2^i) x floor(h / 2^i).
std::vector<ImageF> BuildPyramid(const ImageF& img, int levels);

/// Central-difference gradients (zero on the border).
void Gradients(const ImageF& img, ImageF* gx, ImageF* gy);

/// Number of valid pixels of a depth map.
size_t CountValid(const DepthMap& depth);

}  // namespace tandem
