#include "mesh_files.h"

#include <cstdint>
#include <cstdio>
#include <cstring>

namespace tandem::service {

std::string PlyBytes(const TriangleMesh& m) {
  const bool color = m.colors.size() == m.vertices.size() && !m.colors.empty();
  std::string out = "ply\nformat binary_little_endian 1.0\nelement vertex " + std::to_string(m.vertices.size()) +
                    "\nproperty float x\nproperty float y\nproperty float z\n";
  if (color) out += "property uchar red\nproperty uchar green\nproperty uchar blue\n";
  out += "element face " + std::to_string(m.triangles.size()) + "\nproperty list uchar int vertex_indices\nend_header\n";
  const size_t header = out.size();
  out.resize(header + m.vertices.size() * (color ? 15 : 12) + m.triangles.size() * 13);
  char* p = out.data() + header;
  for (size_t i = 0; i < m.vertices.size(); ++i) {
    std::memcpy(p, m.vertices[i].data(), 12);
    p += 12;
    if (color) {
      p[0] = char(m.colors[i].r), p[1] = char(m.colors[i].g), p[2] = char(m.colors[i].b);
      p += 3;
    }
  }
  for (const auto& t : m.triangles) {
    *p++ = 3;
    const int32_t idx[3] = {t[0], t[1], t[2]};
    std::memcpy(p, idx, 12);
    p += 12;
  }
  return out;
}

std::string ObjBytes(const TriangleMesh& m) {
  const bool color = m.colors.size() == m.vertices.size() && !m.colors.empty();
  std::string out;
  out.reserve(m.vertices.size() * 48 + m.triangles.size() * 24);
  char line[160];
  for (size_t i = 0; i < m.vertices.size(); ++i) {
    const auto& v = m.vertices[i];
    int n = color ? std::snprintf(line, sizeof line, "v %.6f %.6f %.6f %.4f %.4f %.4f\n", v.x(), v.y(), v.z(),
                                  m.colors[i].r / 255.0, m.colors[i].g / 255.0, m.colors[i].b / 255.0)
                  : std::snprintf(line, sizeof line, "v %.6f %.6f %.6f\n", v.x(), v.y(), v.z());
    out.append(line, size_t(n));
  }
  for (const auto& t : m.triangles) {
    int n = std::snprintf(line, sizeof line, "f %d %d %d\n", t[0] + 1, t[1] + 1, t[2] + 1);
    out.append(line, size_t(n));
  }
  return out;
}

}  // namespace tandem::service
