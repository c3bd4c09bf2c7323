#include "tandem/common/mesh.h"

#include <cstring>
#include <fstream>
#include <sstream>

#include <Eigen/Geometry>

namespace tandem {

void TriangleMesh::Append(const TriangleMesh& other) {
  const int offset = static_cast<int>(vertices.size());
  const bool keep_colors = (colors.size() == vertices.size()) && (other.colors.size() == other.vertices.size());
  vertices.insert(vertices.end(), other.vertices.begin(), other.vertices.end());
  if (keep_colors) {
    colors.insert(colors.end(), other.colors.begin(), other.colors.end());
  } else {
    colors.clear();
  }
  // No reserve(size + n) here: an exact reserve per call defeats the
  // vector's geometric growth, and appending block after block (the mesh
  // assembler, a viewer's whole mesh) then copies quadratically.
  for (const Eigen::Vector3i& t : other.triangles) triangles.push_back(t + Eigen::Vector3i::Constant(offset));
}

double TriangleMesh::SurfaceArea() const {
  double area = 0;
  for (const Eigen::Vector3i& t : triangles) {
    const Eigen::Vector3d a = vertices[t[0]].cast<double>();
    const Eigen::Vector3d b = vertices[t[1]].cast<double>();
    const Eigen::Vector3d c = vertices[t[2]].cast<double>();
    area += 0.5 * (b - a).cross(c - a).norm();
  }
  return area;
}

Status TriangleMesh::Validate() const {
  if (!colors.empty() && colors.size() != vertices.size()) {
    return InvalidArgument("mesh has " + std::to_string(colors.size()) + " colours for " +
                           std::to_string(vertices.size()) + " vertices");
  }
  const int n = static_cast<int>(vertices.size());
  for (size_t i = 0; i < triangles.size(); ++i) {
    for (int k = 0; k < 3; ++k) {
      if (triangles[i][k] < 0 || triangles[i][k] >= n) {
        return InvalidArgument("triangle " + std::to_string(i) + " has vertex index " +
                               std::to_string(triangles[i][k]) + " outside [0, " + std::to_string(n) + ")");
      }
    }
  }
  return Status::Ok();
}

Status WritePly(const std::string& path, const TriangleMesh& mesh) {
  TANDEM_RETURN_IF_ERROR(mesh.Validate());
  std::ofstream out(path, std::ios::binary | std::ios::trunc);
  if (!out) return NotFound("cannot create '" + path + "'");
  const bool color = !mesh.colors.empty();
  out << "ply\nformat binary_little_endian 1.0\ncomment written by tandem\n";
  out << "element vertex " << mesh.vertices.size() << "\n";
  out << "property float x\nproperty float y\nproperty float z\n";
  if (color) out << "property uchar red\nproperty uchar green\nproperty uchar blue\n";
  out << "element face " << mesh.triangles.size() << "\n";
  out << "property list uchar int vertex_indices\nend_header\n";
  std::string buf;
  buf.reserve(mesh.vertices.size() * 15 + mesh.triangles.size() * 13);
  for (size_t i = 0; i < mesh.vertices.size(); ++i) {
    buf.append(reinterpret_cast<const char*>(mesh.vertices[i].data()), 12);
    if (color) buf.append(reinterpret_cast<const char*>(&mesh.colors[i]), 3);
  }
  for (const Eigen::Vector3i& t : mesh.triangles) {
    buf.push_back(3);
    buf.append(reinterpret_cast<const char*>(t.data()), 12);
  }
  out.write(buf.data(), static_cast<std::streamsize>(buf.size()));
  out.flush();
  if (!out) return Internal("writing '" + path + "' failed");
  return Status::Ok();
}

namespace {

enum class PlyType { kChar, kUChar, kShort, kUShort, kInt, kUInt, kFloat, kDouble, kInvalid };

PlyType ParsePlyType(const std::string& s) {
  if (s == "char" || s == "int8") return PlyType::kChar;
  if (s == "uchar" || s == "uint8") return PlyType::kUChar;
  if (s == "short" || s == "int16") return PlyType::kShort;
  if (s == "ushort" || s == "uint16") return PlyType::kUShort;
  if (s == "int" || s == "int32") return PlyType::kInt;
  if (s == "uint" || s == "uint32") return PlyType::kUInt;
  if (s == "float" || s == "float32") return PlyType::kFloat;
  if (s == "double" || s == "float64") return PlyType::kDouble;
  return PlyType::kInvalid;
}

size_t PlyTypeSize(PlyType t) {
  switch (t) {
    case PlyType::kChar: case PlyType::kUChar: return 1;
    case PlyType::kShort: case PlyType::kUShort: return 2;
    case PlyType::kInt: case PlyType::kUInt: case PlyType::kFloat: return 4;
    case PlyType::kDouble: return 8;
    default: return 0;
  }
}

double ReadBinaryValue(const char* p, PlyType t) {
  switch (t) {
    case PlyType::kChar: return *reinterpret_cast<const int8_t*>(p);
    case PlyType::kUChar: return *reinterpret_cast<const uint8_t*>(p);
    case PlyType::kShort: { int16_t v; std::memcpy(&v, p, 2); return v; }
    case PlyType::kUShort: { uint16_t v; std::memcpy(&v, p, 2); return v; }
    case PlyType::kInt: { int32_t v; std::memcpy(&v, p, 4); return v; }
    case PlyType::kUInt: { uint32_t v; std::memcpy(&v, p, 4); return v; }
    case PlyType::kFloat: { float v; std::memcpy(&v, p, 4); return v; }
    case PlyType::kDouble: { double v; std::memcpy(&v, p, 8); return v; }
    default: return 0;
  }
}

struct PlyProperty {
  std::string name;
  PlyType type = PlyType::kInvalid;
  bool is_list = false;
  PlyType count_type = PlyType::kInvalid;
};

struct PlyElement {
  std::string name;
  size_t count = 0;
  std::vector<PlyProperty> props;
};

// Reads values of one element in order, from ASCII or binary data.
class PlyReader {
 public:
  PlyReader(const std::string& data, size_t pos, bool ascii) : data_(data), pos_(pos), ascii_(ascii) {
    if (ascii_) ss_.str(data_.substr(pos_));
  }
  bool Read(PlyType t, double* v) {
    if (ascii_) return static_cast<bool>(ss_ >> *v);
    const size_t n = PlyTypeSize(t);
    if (pos_ + n > data_.size()) return false;
    *v = ReadBinaryValue(data_.data() + pos_, t);
    pos_ += n;
    return true;
  }

 private:
  const std::string& data_;
  size_t pos_;
  bool ascii_;
  std::istringstream ss_;
};

}  // namespace

StatusOr<TriangleMesh> ReadPly(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) return NotFound("cannot open mesh '" + path + "'");
  std::string data((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  const size_t end = data.find("end_header");
  if (data.compare(0, 3, "ply") != 0 || end == std::string::npos) {
    return DataLoss("'" + path + "' is not a PLY file (no 'ply' magic or no end_header)");
  }
  size_t body = data.find('\n', end);
  if (body == std::string::npos) return DataLoss("'" + path + "': header not terminated");
  ++body;
  std::istringstream header(data.substr(0, end));
  std::string line;
  bool ascii = false, format_seen = false;
  std::vector<PlyElement> elements;
  while (std::getline(header, line)) {
    if (!line.empty() && line.back() == '\r') line.pop_back();
    std::istringstream ls(line);
    std::string word;
    ls >> word;
    if (word == "format") {
      std::string fmt;
      ls >> fmt;
      if (fmt == "ascii") {
        ascii = true;
      } else if (fmt != "binary_little_endian") {
        return InvalidArgument("'" + path + "': PLY format '" + fmt + "' is not supported");
      }
      format_seen = true;
    } else if (word == "element") {
      PlyElement e;
      ls >> e.name >> e.count;
      elements.push_back(e);
    } else if (word == "property") {
      if (elements.empty()) return DataLoss("'" + path + "': property before any element");
      PlyProperty p;
      std::string type;
      ls >> type;
      if (type == "list") {
        std::string ct, vt;
        ls >> ct >> vt >> p.name;
        p.is_list = true;
        p.count_type = ParsePlyType(ct);
        p.type = ParsePlyType(vt);
      } else {
        p.type = ParsePlyType(type);
        ls >> p.name;
      }
      if (p.type == PlyType::kInvalid || (p.is_list && p.count_type == PlyType::kInvalid)) {
        return DataLoss("'" + path + "': unknown PLY type in '" + line + "'");
      }
      elements.back().props.push_back(p);
    }
  }
  if (!format_seen) return DataLoss("'" + path + "': PLY header has no format line");

  TriangleMesh mesh;
  PlyReader reader(data, body, ascii);
  for (const PlyElement& e : elements) {
    const bool is_vertex = e.name == "vertex";
    const bool is_face = e.name == "face";
    int ix = -1, iy = -1, iz = -1, ir = -1, ig = -1, ib = -1;
    for (size_t k = 0; k < e.props.size(); ++k) {
      const std::string& n = e.props[k].name;
      if (n == "x") ix = int(k);
      if (n == "y") iy = int(k);
      if (n == "z") iz = int(k);
      if (n == "red" || n == "r") ir = int(k);
      if (n == "green" || n == "g") ig = int(k);
      if (n == "blue" || n == "b") ib = int(k);
    }
    if (is_vertex && (ix < 0 || iy < 0 || iz < 0)) return DataLoss("'" + path + "': vertices lack x, y or z");
    const bool has_color = is_vertex && ir >= 0 && ig >= 0 && ib >= 0;
    if (is_vertex) {
      mesh.vertices.reserve(e.count);
      if (has_color) mesh.colors.reserve(e.count);
    }
    std::vector<double> vals(e.props.size());
    for (size_t i = 0; i < e.count; ++i) {
      for (size_t k = 0; k < e.props.size(); ++k) {
        const PlyProperty& p = e.props[k];
        if (!p.is_list) {
          if (!reader.Read(p.type, &vals[k])) {
            return DataLoss("'" + path + "' is truncated in element '" + e.name + "' " + std::to_string(i));
          }
          continue;
        }
        double count_d;
        if (!reader.Read(p.count_type, &count_d) || count_d < 0 || count_d > 1000) {
          return DataLoss("'" + path + "': bad list in element '" + e.name + "' " + std::to_string(i));
        }
        const int count = static_cast<int>(count_d);
        std::vector<int> idx(count);
        for (int c = 0; c < count; ++c) {
          double v;
          if (!reader.Read(p.type, &v)) return DataLoss("'" + path + "' is truncated in face " + std::to_string(i));
          idx[c] = static_cast<int>(v);
        }
        if (is_face && p.name.find("vertex_ind") == 0) {
          for (int c = 1; c + 1 < count; ++c) mesh.triangles.emplace_back(idx[0], idx[c], idx[c + 1]);
        }
      }
      if (is_vertex) {
        mesh.vertices.emplace_back(float(vals[ix]), float(vals[iy]), float(vals[iz]));
        if (has_color) {
          mesh.colors.push_back(Rgb8{uint8_t(vals[ir]), uint8_t(vals[ig]), uint8_t(vals[ib])});
        }
      }
    }
  }
  Status valid = mesh.Validate();
  if (!valid.ok()) return DataLoss("'" + path + "': " + valid.message());
  return mesh;
}

Status WriteObj(const std::string& path, const TriangleMesh& mesh) {
  TANDEM_RETURN_IF_ERROR(mesh.Validate());
  std::ofstream out(path, std::ios::trunc);
  if (!out) return NotFound("cannot create '" + path + "'");
  out << "# written by tandem: " << mesh.vertices.size() << " vertices, " << mesh.triangles.size() << " triangles\n";
  char buf[160];
  const bool color = !mesh.colors.empty();
  for (size_t i = 0; i < mesh.vertices.size(); ++i) {
    const Eigen::Vector3f& v = mesh.vertices[i];
    if (color) {
      const Rgb8& c = mesh.colors[i];
      std::snprintf(buf, sizeof(buf), "v %.6f %.6f %.6f %.4f %.4f %.4f\n", v.x(), v.y(), v.z(), c.r / 255.0,
                    c.g / 255.0, c.b / 255.0);
    } else {
      std::snprintf(buf, sizeof(buf), "v %.6f %.6f %.6f\n", v.x(), v.y(), v.z());
    }
    out << buf;
  }
  for (const Eigen::Vector3i& t : mesh.triangles) out << "f " << t[0] + 1 << ' ' << t[1] + 1 << ' ' << t[2] + 1 << '\n';
  out.flush();
  if (!out) return Internal("writing '" + path + "' failed");
  return Status::Ok();
}

}  // namespace tandem
