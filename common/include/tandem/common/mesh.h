// Triangle meshes with optional per-vertex colours, and their files.
#pragma once

#include <string>
#include <vector>

#include <Eigen/Core>

#include "tandem/common/image.h"
#include "tandem/common/status.h"

namespace tandem {

struct TriangleMesh {
  std::vector<Eigen::Vector3f> vertices;
  std::vector<Rgb8> colors;                // empty, or one per vertex
  std::vector<Eigen::Vector3i> triangles;  // indices into vertices

  bool empty() const { return triangles.empty(); }
  /// Appends another mesh (indices shifted).
  void Append(const TriangleMesh& other);
  /// Sum of triangle areas (m^2).
  double SurfaceArea() const;
  /// Checks indices and colour count; an error names the first bad triangle.
  Status Validate() const;
};

/// Binary little-endian PLY (vertex x y z [red green blue], face list).
Status WritePly(const std::string& path, const TriangleMesh& mesh);
/// Reads ASCII or binary little-endian PLY with float/double vertices and
/// triangle (or polygon, fan-triangulated) faces.
StatusOr<TriangleMesh> ReadPly(const std::string& path);
/// Wavefront OBJ with vertex colours as the common "v x y z r g b" extension.
Status WriteObj(const std::string& path, const TriangleMesh& mesh);

}  // namespace tandem
