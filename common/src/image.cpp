#include "tandem/common/image.h"

#include <algorithm>

namespace tandem {

ImageF ToGray(const ImageRgb& rgb) {
  ImageF out(rgb.width(), rgb.height());
  const Rgb8* in = rgb.data();
  float* o = out.data();
  for (size_t i = 0; i < rgb.size(); ++i) o[i] = 0.299f * in[i].r + 0.587f * in[i].g + 0.114f * in[i].b;
  return out;
}

ImageF ToFloat(const ImageU8& gray) {
  ImageF out(gray.width(), gray.height());
  for (size_t i = 0; i < gray.size(); ++i) out.data()[i] = gray.data()[i];
  return out;
}

ImageU8 ToU8(const ImageF& gray) {
  ImageU8 out(gray.width(), gray.height());
  for (size_t i = 0; i < gray.size(); ++i) {
    const float v = std::clamp(gray.data()[i], 0.0f, 255.0f);
    out.data()[i] = static_cast<uint8_t>(v + 0.5f);
  }
  return out;
}

float SampleBilinear(const ImageF& img, float x, float y) {
  const int x0 = std::min(static_cast<int>(x), img.width() - 2);
  const int y0 = std::min(static_cast<int>(y), img.height() - 2);
  const float ax = x - x0, ay = y - y0;
  const float* r0 = img.row(y0) + x0;
  const float* r1 = img.row(y0 + 1) + x0;
  return (1 - ay) * ((1 - ax) * r0[0] + ax * r0[1]) + ay * ((1 - ax) * r1[0] + ax * r1[1]);
}

ImageF Downsample2x(const ImageF& img) {
  const int w = img.width() / 2, h = img.height() / 2;
  ImageF out(w, h);
  for (int y = 0; y < h; ++y) {
    const float* a = img.row(2 * y);
    const float* b = img.row(2 * y + 1);
    float* o = out.row(y);
    for (int x = 0; x < w; ++x) o[x] = 0.25f * (a[2 * x] + a[2 * x + 1] + b[2 * x] + b[2 * x + 1]);
  }
  return out;
}

DepthMap DownsampleDepth2x(const DepthMap& depth) {
  const int w = depth.width() / 2, h = depth.height() / 2;
  DepthMap out(w, h, 0.0f);
  for (int y = 0; y < h; ++y) {
    for (int x = 0; x < w; ++x) {
      float sum = 0;
      int n = 0;
      for (int dy = 0; dy < 2; ++dy) {
        for (int dx = 0; dx < 2; ++dx) {
          const float d = depth(2 * x + dx, 2 * y + dy);
          if (IsValidDepth(d)) {
            sum += d;
            ++n;
          }
        }
      }
      out(x, y) = n > 0 ? sum / n : 0.0f;
    }
  }
  return out;
}

std::vector<ImageF> BuildPyramid(const ImageF& img, int levels) {
  std::vector<ImageF> pyr;
  pyr.reserve(levels);
  pyr.push_back(img);
  for (int i = 1; i < levels; ++i) pyr.push_back(Downsample2x(pyr.back()));
  return pyr;
}

void Gradients(const ImageF& img, ImageF* gx, ImageF* gy) {
  const int w = img.width(), h = img.height();
  *gx = ImageF(w, h, 0.0f);
  *gy = ImageF(w, h, 0.0f);
  for (int y = 1; y + 1 < h; ++y) {
    const float* r = img.row(y);
    const float* up = img.row(y - 1);
    const float* dn = img.row(y + 1);
    float* ox = gx->row(y);
    float* oy = gy->row(y);
    for (int x = 1; x + 1 < w; ++x) {
      ox[x] = 0.5f * (r[x + 1] - r[x - 1]);
      oy[x] = 0.5f * (dn[x] - up[x]);
    }
  }
}

size_t CountValid(const DepthMap& depth) {
  size_t n = 0;
  for (float d : depth.pixels()) n += IsValidDepth(d) ? 1 : 0;
  return n;
}

}  // namespace tandem
