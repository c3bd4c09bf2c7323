#include "tandem/mesh/mesh_codec.h"

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <limits>

#include "draco/compression/decode.h"
#include "draco/compression/encode.h"
#include "draco/mesh/triangle_soup_mesh_builder.h"

namespace tandem::mesh {

Status MeshCodecOptions::Validate() const {
  if (!(step > 0.0) || !std::isfinite(step)) return InvalidArgument("MeshCodecOptions.step must be > 0");
  if (encoding_speed < 0 || encoding_speed > 10) return InvalidArgument("MeshCodecOptions.encoding_speed must be in [0, 10]");
  if (decoding_speed < 0 || decoding_speed > 10) return InvalidArgument("MeshCodecOptions.decoding_speed must be in [0, 10]");
  return Status::Ok();
}

MeshCodecOptions CodecOptionsForVoxel(double voxel_size, int steps_per_voxel) {
  MeshCodecOptions o;
  o.step = voxel_size / std::max(1, steps_per_voxel);
  return o;
}

// Through an integer, so that -0 becomes +0 as in the encoder.
float SnapToLattice(float value, double step) { return static_cast<float>(double(std::llround(double(value) / step)) * step); }

StatusOr<std::string> EncodeMesh(const TriangleMesh& mesh, const MeshCodecOptions& options) {
  TANDEM_RETURN_IF_ERROR(options.Validate());
  TANDEM_RETURN_IF_ERROR(mesh.Validate());
  if (mesh.triangles.empty()) return std::string();

  // Integer lattice coordinates of every vertex; the quantisation origin is
  // the lowest lattice corner, so Draco's integers are lattice offsets.
  std::vector<Eigen::Matrix<int64_t, 3, 1>> lattice(mesh.vertices.size());
  Eigen::Matrix<int64_t, 3, 1> lo = Eigen::Matrix<int64_t, 3, 1>::Constant(std::numeric_limits<int64_t>::max());
  Eigen::Matrix<int64_t, 3, 1> hi = Eigen::Matrix<int64_t, 3, 1>::Constant(std::numeric_limits<int64_t>::min());
  for (size_t i = 0; i < mesh.vertices.size(); ++i) {
    for (int a = 0; a < 3; ++a) {
      const double q = double(mesh.vertices[i][a]) / options.step;
      if (!std::isfinite(q) || std::abs(q) > double(1ll << 40)) {
        return InvalidArgument("EncodeMesh: vertex " + std::to_string(i) + " is not finite or too far from the origin");
      }
      lattice[i][a] = std::llround(q);  // as SnapToLattice
    }
    lo = lo.cwiseMin(lattice[i]);
    hi = hi.cwiseMax(lattice[i]);
  }
  const int64_t extent = (hi - lo).maxCoeff();
  int bits = 1;
  while (((int64_t(1) << bits) - 1) < extent) ++bits;
  if (bits > 30) return InvalidArgument("EncodeMesh: the mesh spans more than 2^30 lattice steps");

  // Triangles with two corners on the same lattice point carry no surface;
  // Draco would drop them anyway.
  std::vector<int> kept;
  kept.reserve(mesh.triangles.size());
  for (size_t f = 0; f < mesh.triangles.size(); ++f) {
    const Eigen::Vector3i& t = mesh.triangles[f];
    if (lattice[t[0]] != lattice[t[1]] && lattice[t[1]] != lattice[t[2]] && lattice[t[0]] != lattice[t[2]]) {
      kept.push_back(int(f));
    }
  }
  if (kept.empty()) return std::string();

  draco::TriangleSoupMeshBuilder builder;
  builder.Start(static_cast<int>(kept.size()));
  const int pos_att = builder.AddAttribute(draco::GeometryAttribute::POSITION, 3, draco::DT_FLOAT32);
  const bool has_color = !mesh.colors.empty();
  const int col_att = has_color ? builder.AddAttribute(draco::GeometryAttribute::COLOR, 3, draco::DT_UINT8, true) : -1;
  auto snapped = [&](int v) {
    Eigen::Vector3f p;
    for (int a = 0; a < 3; ++a) p[a] = static_cast<float>(double(lattice[v][a]) * options.step);
    return p;
  };
  for (size_t f = 0; f < kept.size(); ++f) {
    const Eigen::Vector3i& t = mesh.triangles[size_t(kept[f])];
    const Eigen::Vector3f p0 = snapped(t[0]), p1 = snapped(t[1]), p2 = snapped(t[2]);
    builder.SetAttributeValuesForFace(pos_att, draco::FaceIndex(uint32_t(f)), p0.data(), p1.data(), p2.data());
    if (has_color) {
      const Rgb8 &c0 = mesh.colors[t[0]], &c1 = mesh.colors[t[1]], &c2 = mesh.colors[t[2]];
      const uint8_t a0[3] = {c0.r, c0.g, c0.b}, a1[3] = {c1.r, c1.g, c1.b}, a2[3] = {c2.r, c2.g, c2.b};
      builder.SetAttributeValuesForFace(col_att, draco::FaceIndex(uint32_t(f)), a0, a1, a2);
    }
  }
  std::unique_ptr<draco::Mesh> dmesh = builder.Finalize();
  if (!dmesh) return Internal("EncodeMesh: Draco could not build the mesh");

  draco::Encoder encoder;
  encoder.SetSpeedOptions(options.encoding_speed, options.decoding_speed);
  float origin[3];
  for (int a = 0; a < 3; ++a) origin[a] = static_cast<float>(double(lo[a]) * options.step);
  const float range = static_cast<float>(double((int64_t(1) << bits) - 1) * options.step);
  encoder.SetAttributeExplicitQuantization(draco::GeometryAttribute::POSITION, bits, 3, origin, range);
  draco::EncoderBuffer buffer;
  const draco::Status st = encoder.EncodeMeshToBuffer(*dmesh, &buffer);
  if (!st.ok()) return Internal(std::string("EncodeMesh: Draco: ") + st.error_msg());
  return std::string(buffer.data(), buffer.size());
}

StatusOr<TriangleMesh> DecodeMesh(const std::string& bytes, const MeshCodecOptions& options) {
  TANDEM_RETURN_IF_ERROR(options.Validate());
  TriangleMesh out;
  if (bytes.empty()) return out;
  draco::DecoderBuffer buffer;
  buffer.Init(bytes.data(), bytes.size());
  auto type = draco::Decoder::GetEncodedGeometryType(&buffer);
  if (!type.ok()) return DataLoss(std::string("DecodeMesh: not a Draco stream: ") + type.status().error_msg());
  if (type.value() != draco::TRIANGULAR_MESH) return DataLoss("DecodeMesh: the Draco stream is not a triangle mesh");
  draco::Decoder decoder;
  auto decoded = decoder.DecodeMeshFromBuffer(&buffer);
  if (!decoded.ok()) return DataLoss(std::string("DecodeMesh: Draco: ") + decoded.status().error_msg());
  const draco::Mesh& m = *decoded.value();
  const draco::PointAttribute* pos = m.GetNamedAttribute(draco::GeometryAttribute::POSITION);
  if (pos == nullptr || pos->num_components() != 3) return DataLoss("DecodeMesh: the mesh has no 3D positions");
  const draco::PointAttribute* col = m.GetNamedAttribute(draco::GeometryAttribute::COLOR);
  if (col != nullptr && col->num_components() < 3) col = nullptr;

  const uint32_t num_points = m.num_points();
  out.vertices.resize(num_points);
  if (col != nullptr) out.colors.resize(num_points);
  for (uint32_t p = 0; p < num_points; ++p) {
    const draco::PointIndex pi(p);
    float v[3];
    if (!pos->ConvertValue<float, 3>(pos->mapped_index(pi), v)) return DataLoss("DecodeMesh: unreadable position");
    for (int a = 0; a < 3; ++a) {
      if (!std::isfinite(v[a])) return DataLoss("DecodeMesh: non-finite position");
      out.vertices[p][a] = SnapToLattice(v[a], options.step);
    }
    if (col != nullptr) {
      uint8_t c[3];
      if (!col->ConvertValue<uint8_t, 3>(col->mapped_index(pi), c)) return DataLoss("DecodeMesh: unreadable colour");
      out.colors[p] = {c[0], c[1], c[2]};
    }
  }
  out.triangles.resize(m.num_faces());
  for (uint32_t f = 0; f < m.num_faces(); ++f) {
    const draco::Mesh::Face& face = m.face(draco::FaceIndex(f));
    for (int k = 0; k < 3; ++k) {
      const uint32_t idx = face[k].value();
      if (idx >= num_points) return DataLoss("DecodeMesh: face index out of range");
      out.triangles[f][k] = static_cast<int>(idx);
    }
  }
  return out;
}

}  // namespace tandem::mesh
