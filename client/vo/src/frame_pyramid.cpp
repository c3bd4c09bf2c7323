#include "tandem/vo/frame_pyramid.h"

#include <cassert>

namespace tandem::vo {

FramePyramid FramePyramid::Build(const ImageF& image, const PinholeCamera& camera, int levels) {
  assert(levels >= 1 && image.width() == camera.width && image.height() == camera.height);
  FramePyramid p;
  p.image = BuildPyramid(image, levels);
  p.gx.resize(levels);
  p.gy.resize(levels);
  p.camera.resize(levels);
  for (int l = 0; l < levels; ++l) {
    Gradients(p.image[l], &p.gx[l], &p.gy[l]);
    p.camera[l] = camera.AtLevel(l);
  }
  return p;
}

ImageF SmoothBinomial3(const ImageF& in) {
  const int w = in.width(), h = in.height();
  ImageF tmp = in, out = in;
  for (int y = 0; y < h; ++y)
    for (int x = 1; x + 1 < w; ++x) tmp(x, y) = 0.25f * (in(x - 1, y) + 2 * in(x, y) + in(x + 1, y));
  for (int y = 1; y + 1 < h; ++y)
    for (int x = 0; x < w; ++x) out(x, y) = 0.25f * (tmp(x, y - 1) + 2 * tmp(x, y) + tmp(x, y + 1));
  return out;
}

}  // namespace tandem::vo
