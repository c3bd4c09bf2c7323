// Which changed block meshes are worth sending to viewers. Fusing a keyframe
// re-meshes every block in its view (~7000 at 1 cm), but once a surface has
// been seen a few times most of those meshes move by a fraction of a
// millimetre: tandem_bench_mesh_codec, 12 keyframes 4 frames apart, sends
// 52 % of the changed blocks at the sixth keyframe and 37 % at the twelfth
// at 0.1 voxel.
// A block is sent when its triangles or vertex count changed, any vertex
// moved by more than the tolerance, or any vertex colour channel changed by
// more than kColorTolerance, all against the copy last sent, so what a
// viewer holds never drifts by more than the tolerance from the map. An
// exact pass sends every block that differs from its last sent copy at all.
#pragma once

#include <cstddef>
#include <cstdint>
#include <unordered_map>
#include <vector>

#include "tandem/common/image.h"
#include "tandem/tsdf/tsdf_map.h"

namespace tandem::service {

class BlockSendFilter {
 public:
  /// Colour change (of 255) below which a block is not re-sent.
  static constexpr int kColorTolerance = 8;

  /// `min_change`: the vertex tolerance in map units (>= 0).
  explicit BlockSendFilter(double min_change) : min_change_sq_(float(min_change * min_change)) {}

  /// Whether `b` should go to viewers: it differs from the copy last sent by
  /// more than the tolerances (exact: by anything). A block never sent is
  /// sent, an empty one too (viewers hold every allocated block, empty ones
  /// as "no surface"). Thread-safe with other ShouldSend calls (not with Sent).
  bool ShouldSend(const tsdf::BlockMesh& b, bool exact) const;
  /// Remembers `b` as sent.
  void Sent(const tsdf::BlockMesh& b);
  /// Blocks with a sent copy.
  size_t size() const { return sent_.size(); }

 private:
  struct Copy {
    size_t triangles = 0;
    uint64_t triangle_hash = 0;  // of the vertex indices: the same counts can hide other triangles
    std::vector<Eigen::Vector3f> vertices;
    std::vector<Rgb8> colors;
  };
  float min_change_sq_;
  std::unordered_map<tsdf::BlockIndex, Copy, tsdf::BlockIndexHash> sent_;
};

}  // namespace tandem::service
