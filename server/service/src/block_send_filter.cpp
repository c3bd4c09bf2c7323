#include "tandem/service/block_send_filter.h"

#include <cstdlib>

namespace tandem::service {
namespace {

// FNV-1a over the triangles' vertex indices.
uint64_t TriangleHash(const TriangleMesh& m) {
  uint64_t h = 1469598103934665603ull;
  for (const Eigen::Vector3i& t : m.triangles) {
    for (int k = 0; k < 3; ++k) {
      h ^= uint64_t(uint32_t(t[k]));
      h *= 1099511628211ull;
    }
  }
  return h;
}

}  // namespace

bool BlockSendFilter::ShouldSend(const tsdf::BlockMesh& b, bool exact) const {
  auto it = sent_.find(b.index);
  if (it == sent_.end()) return true;
  const Copy& c = it->second;
  const TriangleMesh& m = b.mesh;
  if (c.triangles != m.triangles.size() || c.vertices.size() != m.vertices.size() ||
      c.colors.size() != m.colors.size() || c.triangle_hash != TriangleHash(m)) {
    return true;
  }
  const float tol_sq = exact ? 0.0f : min_change_sq_;
  for (size_t v = 0; v < m.vertices.size(); ++v) {
    if ((m.vertices[v] - c.vertices[v]).squaredNorm() > tol_sq) return true;
  }
  const int tol = exact ? 0 : kColorTolerance;
  for (size_t v = 0; v < m.colors.size(); ++v) {
    const Rgb8 &a = m.colors[v], &o = c.colors[v];
    if (std::abs(int(a.r) - int(o.r)) > tol || std::abs(int(a.g) - int(o.g)) > tol ||
        std::abs(int(a.b) - int(o.b)) > tol) {
      return true;
    }
  }
  return false;
}

void BlockSendFilter::Sent(const tsdf::BlockMesh& b) {
  Copy& c = sent_[b.index];
  c.triangles = b.mesh.triangles.size();
  c.triangle_hash = TriangleHash(b.mesh);
  c.vertices = b.mesh.vertices;
  c.colors = b.mesh.colors;
}

}  // namespace tandem::service
