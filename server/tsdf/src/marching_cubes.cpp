#include "tandem/tsdf/marching_cubes.h"

#include <cassert>
#include <vector>

namespace tandem::tsdf {

// Edges ordered by axis: 0-3 along x, 4-7 along y, 8-11 along z.
const int kEdgeCorners[12][2] = {
    {0, 1}, {2, 3}, {4, 5}, {6, 7},  // x
    {0, 2}, {1, 3}, {4, 6}, {5, 7},  // y
    {0, 4}, {1, 5}, {2, 6}, {3, 7},  // z
};

namespace {

int EdgeBetween(int a, int b) {
  for (int e = 0; e < 12; ++e) {
    if ((kEdgeCorners[e][0] == a && kEdgeCorners[e][1] == b) || (kEdgeCorners[e][0] == b && kEdgeCorners[e][1] == a)) {
      return e;
    }
  }
  assert(false && "corners are not adjacent");
  return -1;
}

// The four corners of each face in counter-clockwise order seen from outside
// the cube. Face (axis a, side s): outward normal (2s - 1) e_a; the two other
// axes (u, v) with e_u x e_v = e_a give CCW order (0,0) (1,0) (1,1) (0,1) for
// s = 1, and the reverse for s = 0.
std::array<std::array<int, 4>, 6> FaceCorners() {
  std::array<std::array<int, 4>, 6> faces{};
  int f = 0;
  for (int a = 0; a < 3; ++a) {
    const int u = (a + 1) % 3, v = (a + 2) % 3;
    for (int s = 0; s < 2; ++s) {
      const int uv[4][2] = {{0, 0}, {1, 0}, {1, 1}, {0, 1}};
      for (int i = 0; i < 4; ++i) {
        const int k = s == 1 ? i : 3 - i;
        const int bits = (s << a) | (uv[k][0] << u) | (uv[k][1] << v);
        faces[f][i] = bits;
      }
      ++f;
    }
  }
  return faces;
}

CubeCase BuildCase(int mask) {
  static const auto faces = FaceCorners();
  auto inside = [mask](int corner) { return (mask >> corner) & 1; };
  // next_edge[e] = the edge that follows e on the surface's boundary loop.
  int next_edge[12];
  for (int& e : next_edge) e = -1;
  for (const auto& face : faces) {
    // Crossings in CCW order: entering the inside (+ -> -) or leaving it.
    int crossing_edge[4];
    bool entering[4];
    int n = 0;
    for (int i = 0; i < 4; ++i) {
      const int a = face[i], b = face[(i + 1) % 4];
      if (inside(a) != inside(b)) {
        crossing_edge[n] = EdgeBetween(a, b);
        entering[n] = inside(b);
        ++n;
      }
    }
    // Each entry pairs with the next exit: one segment per run of inside
    // corners, directed exit -> entry. Loops chained this way wind around
    // the inside region; the triangles below are emitted reversed so their
    // normals point out of it.
    for (int i = 0; i < n; ++i) {
      if (!entering[i]) continue;
      for (int j = 1; j < n; ++j) {
        const int k = (i + j) % n;
        if (!entering[k]) {
          next_edge[crossing_edge[k]] = crossing_edge[i];
          break;
        }
      }
    }
  }
  CubeCase c;
  bool used[12] = {};
  for (int start = 0; start < 12; ++start) {
    if (next_edge[start] < 0 || used[start]) continue;
    std::vector<int> loop;
    for (int e = start; !used[e]; e = next_edge[e]) {
      used[e] = true;
      loop.push_back(e);
      assert(next_edge[e] >= 0);
    }
    for (size_t t = 1; t + 1 < loop.size(); ++t) {
      c.edges[c.num_triangles][0] = static_cast<uint8_t>(loop[0]);
      c.edges[c.num_triangles][1] = static_cast<uint8_t>(loop[t + 1]);
      c.edges[c.num_triangles][2] = static_cast<uint8_t>(loop[t]);
      ++c.num_triangles;
    }
  }
  return c;
}

}  // namespace

const std::array<CubeCase, 256>& CubeCases() {
  static const std::array<CubeCase, 256> cases = [] {
    std::array<CubeCase, 256> all;
    for (int m = 0; m < 256; ++m) all[m] = BuildCase(m);
    return all;
  }();
  return cases;
}

}  // namespace tandem::tsdf
