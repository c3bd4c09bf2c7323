#include "tandem/render/scene.h"

#include <algorithm>
#include <cmath>
#include <string>

#include "tandem/render/internal/shading.h"
#include "tandem/render/random.h"

namespace tandem::render {
namespace {

constexpr double kPi = 3.14159265358979323846;

// Streams of the scene seed, so that changing one part (e.g. the number of
// materials drawn) does not reshuffle the others.
enum SeedStream : uint64_t { kStreamLayout = 1, kStreamMaterials = 2, kStreamLights = 3 };

double EllipseDistance(const Eigen::Vector2d& p, const CameraRegion& region) {
  double best = 1e30;
  constexpr int kSamples = 720;
  for (int i = 0; i < kSamples; ++i) {
    const double t = 2.0 * kPi * i / kSamples;
    const Eigen::Vector2d e = region.center + Eigen::Vector2d(region.semi_axes_m.x() * std::cos(t),
                                                              region.semi_axes_m.y() * std::sin(t));
    best = std::min(best, (p - e).norm());
  }
  return best;
}

Eigen::Quaterniond RandomRotation(Rng* rng) {
  Eigen::Vector4d q(rng->Normal(), rng->Normal(), rng->Normal(), rng->Normal());
  if (q.norm() < 1e-6) return Eigen::Quaterniond::Identity();
  q.normalize();
  return Eigen::Quaterniond(q[0], q[1], q[2], q[3]);
}

Eigen::Quaterniond Yaw(double angle) { return Eigen::Quaterniond(Eigen::AngleAxisd(angle, Eigen::Vector3d::UnitZ())); }

struct Footprint {
  Eigen::Vector2d center;
  double radius;
};

}  // namespace

Status SceneOptions::Validate() const {
  for (int k = 0; k < 3; ++k) {
    const std::string axis(1, "xyz"[k]);
    if (!(room_min_size_m[k] > 0.0) || !(room_max_size_m[k] >= room_min_size_m[k])) {
      return InvalidArgument("SceneOptions.room_min_size_m/room_max_size_m: need 0 < min <= max on " + axis);
    }
  }
  if (room_min_size_m.x() < 3.0 || room_min_size_m.y() < 3.0) {
    return InvalidArgument("SceneOptions.room_min_size_m: length and width must be >= 3 m (camera band needs room)");
  }
  if (room_min_size_m.z() < 2.2 || room_max_size_m.z() > 10.0) {
    return InvalidArgument("SceneOptions.room_min_size_m: height must lie in [2.2, 10] m");
  }
  if (room_max_size_m.x() > 50.0 || room_max_size_m.y() > 50.0) {
    return InvalidArgument("SceneOptions.room_max_size_m: length and width must be <= 50 m");
  }
  if (min_objects < 0 || max_objects < min_objects || max_objects > 200) {
    return InvalidArgument("SceneOptions.min_objects/max_objects: need 0 <= min <= max <= 200");
  }
  if (!(object_min_size_m > 0.01) || !(object_max_size_m >= object_min_size_m) || object_max_size_m > 3.0) {
    return InvalidArgument("SceneOptions.object_min_size_m/object_max_size_m: need 0.01 < min <= max <= 3");
  }
  if (min_lights < 1 || max_lights < min_lights || max_lights > 8) {
    return InvalidArgument("SceneOptions.min_lights/max_lights: need 1 <= min <= max <= 8");
  }
  if (curved_segments < 8 || curved_segments > 512) {
    return InvalidArgument("SceneOptions.curved_segments: must lie in [8, 512]");
  }
  if (!(room_cell_m >= 0.05)) return InvalidArgument("SceneOptions.room_cell_m: must be >= 0.05 m");
  if (!(path_clearance_m >= 0.0) || path_clearance_m > 2.0) {
    return InvalidArgument("SceneOptions.path_clearance_m: must lie in [0, 2] m");
  }
  return Status::Ok();
}

double ObjectSignedDistance(const SceneObject& object, const Eigen::Vector3d& p_world) {
  const Eigen::Vector3d p = object.T_world_object.inverse() * p_world;
  const Eigen::Vector3d& h = object.half_extents_m;
  switch (object.type) {
    case PrimitiveType::kSphere:
      return p.norm() - h.x();
    case PrimitiveType::kCylinder: {
      const Eigen::Vector2d q(std::hypot(p.x(), p.y()) - h.x(), std::abs(p.z()) - h.z());
      return q.cwiseMax(0.0).norm() + std::min(q.maxCoeff(), 0.0);
    }
    case PrimitiveType::kBox: {
      const Eigen::Vector3d q = p.cwiseAbs() - h;
      return q.cwiseMax(0.0).norm() + std::min(q.maxCoeff(), 0.0);
    }
  }
  return 1e30;
}

double Scene::Clearance(const Eigen::Vector3d& p) const {
  double d = std::min({p.x(), room_size_m_.x() - p.x(), p.y(), room_size_m_.y() - p.y(), p.z(),
                       room_size_m_.z() - p.z()});
  for (const SceneObject& object : objects_) d = std::min(d, ObjectSignedDistance(object, p));
  return d;
}

Eigen::Vector3f Scene::Radiance(int surface, const Eigen::Vector3f& p_world, const Eigen::Vector3f& n_world) const {
  const Surface& s = surfaces_[size_t(surface)];
  const Eigen::Isometry3f T = s.T_local_world.cast<float>();
  const Eigen::Vector3f albedo = EvaluateAlbedo(s.material, T * p_world, T.linear() * n_world);
  std::vector<internal::LightF> lights;
  for (const PointLight& l : lights_) {
    lights.push_back({l.position_world.cast<float>(), float(l.intensity), float(1.0 / (l.falloff_m * l.falloff_m))});
  }
  return internal::Shade(albedo, p_world, n_world, float(ambient_), lights.data(), int(lights.size()));
}

/// Builds the scene; a friend of Scene.
class SceneBuilder {
 public:
  SceneBuilder(const SceneOptions& options, uint64_t seed) : options_(options), seed_(seed) {}

  Scene Build() {
    Rng layout(MixSeed(seed_, kStreamLayout));
    Rng materials(MixSeed(seed_, kStreamMaterials));
    Rng lights(MixSeed(seed_, kStreamLights));
    for (int k = 0; k < 3; ++k) {
      scene_.room_size_m_[k] = layout.Uniform(options_.room_min_size_m[k], options_.room_max_size_m[k]);
    }
    const Eigen::Vector3d& L = scene_.room_size_m_;
    CameraRegion& region = scene_.camera_region_;
    region.center = Eigen::Vector2d(L.x() / 2 + layout.Uniform(-0.2, 0.2), L.y() / 2 + layout.Uniform(-0.2, 0.2));
    region.semi_axes_m = Eigen::Vector2d(std::max(0.5, L.x() / 2 - 1.4 + layout.Uniform(-0.2, 0.2)),
                                         std::max(0.5, L.y() / 2 - 1.4 + layout.Uniform(-0.2, 0.2)));
    region.half_width_m = 0.15;
    region.min_height_m = 1.15;
    region.max_height_m = 1.65;

    PlaceObjects(&layout, &materials);
    AddLights(&lights);
    BuildMesh(&materials);
    return std::move(scene_);
  }

 private:
  bool SampleFloorPosition(double radius, Rng* rng, Eigen::Vector2d* center) {
    const Eigen::Vector3d& L = scene_.room_size_m_;
    const CameraRegion& region = scene_.camera_region_;
    const double margin = 0.02;
    if (2 * (radius + margin) >= std::min(L.x(), L.y())) return false;
    for (int attempt = 0; attempt < 100; ++attempt) {
      const Eigen::Vector2d c(rng->Uniform(radius + margin, L.x() - radius - margin),
                              rng->Uniform(radius + margin, L.y() - radius - margin));
      if (EllipseDistance(c, region) < region.half_width_m + options_.path_clearance_m + radius) continue;
      bool overlaps = false;
      for (const Footprint& f : footprints_) overlaps |= (c - f.center).norm() < f.radius + radius + 0.05;
      if (overlaps) continue;
      *center = c;
      return true;
    }
    return false;
  }

  void PlaceObjects(Rng* rng, Rng* materials) {
    const int count = rng->UniformInt(options_.min_objects, options_.max_objects);
    const double smin = options_.object_min_size_m / 2, smax = options_.object_max_size_m / 2;
    std::vector<int> bases;  // untilted floor boxes with a low enough top
    for (int i = 0; i < count; ++i) {
      const double u = rng->Uniform();
      SceneObject object;
      object.material = RandomMaterial(SurfaceKind::kObject, materials);
      bool placed = false;
      for (int shrink = 0; shrink < 5 && !placed; ++shrink) {
        const double s = std::pow(0.8, shrink);
        Eigen::Vector2d c;
        if (u < 0.40) {  // box on the floor
          object.type = PrimitiveType::kBox;
          object.half_extents_m = s * Eigen::Vector3d(rng->Uniform(smin, smax), rng->Uniform(smin, smax),
                                                      rng->Uniform(smin, std::max(smin, 0.8)));
          const double r = object.half_extents_m.head<2>().norm();
          if (!SampleFloorPosition(r, rng, &c)) continue;
          if (InIsland(c)) object.half_extents_m.z() = std::min(object.half_extents_m.z(), kIslandHalfHeight);
          object.T_world_object = SE3(Yaw(rng->Uniform(0, 2 * kPi)), Eigen::Vector3d(c.x(), c.y(), object.half_extents_m.z() - 0.002));
          footprints_.push_back({c, r});
          if (object.half_extents_m.z() < 0.5) bases.push_back(int(scene_.objects_.size()));
          placed = true;
        } else if (u < 0.55 || (u < 0.70 && bases.empty())) {  // tilted box leaning on the floor
          object.type = PrimitiveType::kBox;
          object.half_extents_m = s * Eigen::Vector3d(rng->Uniform(smin, std::max(smin, 0.4)),
                                                      rng->Uniform(smin, std::max(smin, 0.4)),
                                                      rng->Uniform(smin, std::max(smin, 0.4)));
          const double r = object.half_extents_m.norm();
          if (!SampleFloorPosition(r, rng, &c)) continue;
          const Eigen::Quaterniond q = RandomRotation(rng);
          double min_z = 1e30;
          for (int k = 0; k < 8; ++k) {
            const Eigen::Vector3d corner((k & 1) ? 1 : -1, (k & 2) ? 1 : -1, (k & 4) ? 1 : -1);
            min_z = std::min(min_z, (q * corner.cwiseProduct(object.half_extents_m)).z());
          }
          object.T_world_object = SE3(q, Eigen::Vector3d(c.x(), c.y(), -min_z - 0.01));
          footprints_.push_back({c, r});
          placed = true;
        } else if (u < 0.70) {  // box stacked on a floor box
          const SceneObject& base = scene_.objects_[size_t(bases[size_t(rng->UniformInt(0, int(bases.size()) - 1))])];
          const double bx = base.half_extents_m.x(), by = base.half_extents_m.y();
          const double m = std::min(bx, by);
          object.type = PrimitiveType::kBox;
          object.half_extents_m = Eigen::Vector3d(rng->Uniform(0.4, 0.9) * m, rng->Uniform(0.4, 0.9) * m,
                                                  s * rng->Uniform(smin, std::max(smin, 0.3)));
          if (InIsland(base.T_world_object.translation().head<2>())) {
            object.half_extents_m.z() = std::min(object.half_extents_m.z(), 0.5 * kIslandHalfHeight);
          }
          const Eigen::Vector3d offset(rng->Uniform(-0.2, 0.2) * bx, rng->Uniform(-0.2, 0.2) * by,
                                       base.half_extents_m.z() + object.half_extents_m.z() - 0.002);
          object.T_world_object =
              SE3(base.T_world_object.quaternion() * Yaw(rng->Uniform(-0.6, 0.6)), base.T_world_object * offset);
          placed = true;
        } else if (u < 0.85) {  // cylinder, standing or lying
          object.type = PrimitiveType::kCylinder;
          const double radius = s * rng->Uniform(smin, std::max(smin, 0.35));
          const double half_height = s * rng->Uniform(smin, std::max(smin, 0.7));
          object.half_extents_m = Eigen::Vector3d(radius, radius, half_height);
          const bool lying = rng->Bernoulli(0.3);
          const double r = lying ? std::hypot(radius, half_height) : radius;
          if (!SampleFloorPosition(r, rng, &c)) continue;
          if (lying) {
            const Eigen::Quaterniond q = Yaw(rng->Uniform(0, 2 * kPi)) *
                                         Eigen::Quaterniond(Eigen::AngleAxisd(kPi / 2, Eigen::Vector3d::UnitX()));
            object.T_world_object = SE3(q, Eigen::Vector3d(c.x(), c.y(), radius - 0.005));
          } else {
            if (InIsland(c)) object.half_extents_m.z() = std::min(half_height, kIslandHalfHeight);
            object.T_world_object =
                SE3(RandomRotationAboutZ(rng), Eigen::Vector3d(c.x(), c.y(), object.half_extents_m.z() - 0.002));
          }
          footprints_.push_back({c, r});
          placed = true;
        } else {  // sphere on the floor or on a box
          object.type = PrimitiveType::kSphere;
          const double radius = s * rng->Uniform(smin, std::max(smin, 0.4));
          object.half_extents_m = Eigen::Vector3d::Constant(radius);
          if (!bases.empty() && rng->Bernoulli(0.4)) {
            const SceneObject& base = scene_.objects_[size_t(bases[size_t(rng->UniformInt(0, int(bases.size()) - 1))])];
            const double r = std::min({radius, base.half_extents_m.x(), base.half_extents_m.y()});
            object.half_extents_m = Eigen::Vector3d::Constant(r);
            object.T_world_object = SE3(RandomRotation(rng),
                                        base.T_world_object * Eigen::Vector3d(0, 0, base.half_extents_m.z() + r - 0.01));
            placed = true;
          } else {
            if (!SampleFloorPosition(radius, rng, &c)) continue;
            object.T_world_object = SE3(RandomRotation(rng), Eigen::Vector3d(c.x(), c.y(), radius - 0.01));
            footprints_.push_back({c, radius});
            placed = true;
          }
        }
      }
      if (placed) scene_.objects_.push_back(object);
    }
  }

  // Inside the camera ellipse objects stay low, so the camera sees over them.
  static constexpr double kIslandHalfHeight = 0.4;
  bool InIsland(const Eigen::Vector2d& c) const {
    const CameraRegion& region = scene_.camera_region_;
    return (c - region.center).cwiseQuotient(region.semi_axes_m).squaredNorm() < 1.0;
  }

  static Eigen::Quaterniond RandomRotationAboutZ(Rng* rng) { return Yaw(rng->Uniform(0, 2 * kPi)); }

  void AddLights(Rng* rng) {
    const Eigen::Vector3d& L = scene_.room_size_m_;
    const int n = rng->UniformInt(options_.min_lights, options_.max_lights);
    scene_.ambient_ = rng->Uniform(0.22, 0.35);
    for (int i = 0; i < n; ++i) {
      PointLight light;
      light.position_world = Eigen::Vector3d(rng->Uniform(0.6, L.x() - 0.6), rng->Uniform(0.6, L.y() - 0.6),
                                             L.z() - rng->Uniform(0.3, 0.5));
      light.intensity = rng->Uniform(0.9, 1.4) * 1.6 / (n + 0.6);
      light.falloff_m = rng->Uniform(2.0, 3.5);
      scene_.lights_.push_back(light);
    }
  }

  int AddSurface(const Material& material, const SE3& T_local_world) {
    scene_.surfaces_.push_back({material, T_local_world});
    return int(scene_.surfaces_.size()) - 1;
  }

  int AddVertex(const Eigen::Vector3f& p) {
    scene_.mesh_.vertices.push_back(p);
    return int(scene_.mesh_.vertices.size()) - 1;
  }

  void AddTriangle(int a, int b, int c, int surface, NormalKind kind) {
    const auto& v = scene_.mesh_.vertices;
    const Eigen::Vector3d n = (v[size_t(b)] - v[size_t(a)]).cast<double>().cross((v[size_t(c)] - v[size_t(a)]).cast<double>());
    if (n.norm() < 1e-12) return;  // degenerate (sphere poles)
    scene_.mesh_.triangles.emplace_back(a, b, c);
    scene_.triangle_surface_.push_back(surface);
    scene_.triangle_normal_kind_.push_back(kind);
    scene_.triangle_normals_.push_back(n.normalized().cast<float>());
  }

  // A planar grid origin + a u + b v, a, b in [0, 1]; normal u x v.
  void AddGrid(const Eigen::Vector3d& origin, const Eigen::Vector3d& u, const Eigen::Vector3d& v, int nu, int nv,
               int surface) {
    const int base = int(scene_.mesh_.vertices.size());
    for (int j = 0; j <= nv; ++j) {
      for (int i = 0; i <= nu; ++i) {
        AddVertex((origin + u * (double(i) / nu) + v * (double(j) / nv)).cast<float>());
      }
    }
    for (int j = 0; j < nv; ++j) {
      for (int i = 0; i < nu; ++i) {
        const int a = base + j * (nu + 1) + i;
        AddTriangle(a, a + 1, a + nu + 2, surface, NormalKind::kFlat);
        AddTriangle(a, a + nu + 2, a + nu + 1, surface, NormalKind::kFlat);
      }
    }
  }

  void AddRoom(Rng* materials) {
    const Eigen::Vector3d& L = scene_.room_size_m_;
    const int nx = std::max(1, int(std::ceil(L.x() / options_.room_cell_m)));
    const int ny = std::max(1, int(std::ceil(L.y() / options_.room_cell_m)));
    const int nz = std::max(1, int(std::ceil(L.z() / options_.room_cell_m)));
    const Eigen::Vector3d X(L.x(), 0, 0), Y(0, L.y(), 0), Z(0, 0, L.z()), O = Eigen::Vector3d::Zero();
    const int floor = AddSurface(RandomMaterial(SurfaceKind::kFloor, materials), SE3());
    const int ceiling = AddSurface(RandomMaterial(SurfaceKind::kCeiling, materials), SE3());
    const bool shared_walls = materials->Bernoulli(0.5);
    int walls[4];
    for (int k = 0; k < 4; ++k) {
      walls[k] = (shared_walls && k > 0)
                     ? walls[0]
                     : AddSurface(RandomMaterial(SurfaceKind::kWall, materials), SE3());
    }
    AddGrid(O, X, Y, nx, ny, floor);
    AddGrid(Z, Y, X, ny, nx, ceiling);
    AddGrid(O, Z, X, nz, nx, walls[0]);  // y = 0
    AddGrid(Y, X, Z, nx, nz, walls[1]);  // y = L.y
    AddGrid(O, Y, Z, ny, nz, walls[2]);  // x = 0
    AddGrid(X, Z, Y, nz, ny, walls[3]);  // x = L.x
  }

  void AddBox(const SceneObject& o, int surface) {
    const Eigen::Vector3d& h = o.half_extents_m;
    Eigen::Vector3f corner[8];
    for (int k = 0; k < 8; ++k) {
      const Eigen::Vector3d c((k & 1) ? h.x() : -h.x(), (k & 2) ? h.y() : -h.y(), (k & 4) ? h.z() : -h.z());
      corner[k] = (o.T_world_object * c).cast<float>();
    }
    // Faces as corner indices, counter-clockwise seen from outside.
    static const int kFaces[6][4] = {{0, 2, 3, 1}, {4, 5, 7, 6}, {0, 1, 5, 4},
                                     {2, 6, 7, 3}, {0, 4, 6, 2}, {1, 3, 7, 5}};
    for (const auto& f : kFaces) {
      const int a = AddVertex(corner[f[0]]), b = AddVertex(corner[f[1]]);
      const int c = AddVertex(corner[f[2]]), d = AddVertex(corner[f[3]]);
      AddTriangle(a, b, c, surface, NormalKind::kFlat);
      AddTriangle(a, c, d, surface, NormalKind::kFlat);
    }
  }

  void AddCylinder(const SceneObject& o, int surface) {
    const int n = options_.curved_segments;
    const double r = o.half_extents_m.x(), hh = o.half_extents_m.z();
    std::vector<Eigen::Vector3f> bottom(static_cast<size_t>(n)), top(static_cast<size_t>(n));
    for (int k = 0; k < n; ++k) {
      const double t = 2.0 * kPi * k / n;
      bottom[size_t(k)] = (o.T_world_object * Eigen::Vector3d(r * std::cos(t), r * std::sin(t), -hh)).cast<float>();
      top[size_t(k)] = (o.T_world_object * Eigen::Vector3d(r * std::cos(t), r * std::sin(t), hh)).cast<float>();
    }
    const Eigen::Vector3f bottom_center = (o.T_world_object * Eigen::Vector3d(0, 0, -hh)).cast<float>();
    const Eigen::Vector3f top_center = (o.T_world_object * Eigen::Vector3d(0, 0, hh)).cast<float>();
    for (int k = 0; k < n; ++k) {
      const size_t k1 = size_t((k + 1) % n);
      const int b0 = AddVertex(bottom[size_t(k)]), b1 = AddVertex(bottom[k1]);
      const int t0 = AddVertex(top[size_t(k)]), t1 = AddVertex(top[k1]);
      AddTriangle(b0, b1, t1, surface, NormalKind::kCylinderSide);
      AddTriangle(b0, t1, t0, surface, NormalKind::kCylinderSide);
      const int tc = AddVertex(top_center), t0c = AddVertex(top[size_t(k)]), t1c = AddVertex(top[k1]);
      AddTriangle(tc, t0c, t1c, surface, NormalKind::kFlat);
      const int bc = AddVertex(bottom_center), b0c = AddVertex(bottom[size_t(k)]), b1c = AddVertex(bottom[k1]);
      AddTriangle(bc, b1c, b0c, surface, NormalKind::kFlat);
    }
  }

  void AddSphere(const SceneObject& o, int surface) {
    const int n = options_.curved_segments, m = std::max(4, n / 2);
    const double r = o.half_extents_m.x();
    auto point = [&](int i, int j) -> Eigen::Vector3f {
      const double phi = kPi * i / m, theta = 2.0 * kPi * (j % n) / n;
      const Eigen::Vector3d p(r * std::sin(phi) * std::cos(theta), r * std::sin(phi) * std::sin(theta), r * std::cos(phi));
      return (o.T_world_object * p).cast<float>();
    };
    const int base = int(scene_.mesh_.vertices.size());
    for (int i = 0; i <= m; ++i) {
      for (int j = 0; j < n; ++j) AddVertex(i == 0 ? point(0, 0) : i == m ? point(m, 0) : point(i, j));
    }
    auto index = [&](int i, int j) { return base + i * n + (j % n); };
    for (int i = 0; i < m; ++i) {
      for (int j = 0; j < n; ++j) {
        if (i != m - 1) AddTriangle(index(i, j), index(i + 1, j), index(i + 1, j + 1), surface, NormalKind::kSphere);
        if (i != 0) AddTriangle(index(i, j), index(i + 1, j + 1), index(i, j + 1), surface, NormalKind::kSphere);
      }
    }
  }

  void BuildMesh(Rng* materials) {
    AddRoom(materials);
    for (const SceneObject& o : scene_.objects_) {
      const int surface = AddSurface(o.material, o.T_world_object.inverse());
      switch (o.type) {
        case PrimitiveType::kBox: AddBox(o, surface); break;
        case PrimitiveType::kCylinder: AddCylinder(o, surface); break;
        case PrimitiveType::kSphere: AddSphere(o, surface); break;
      }
    }
    ColorVertices();
  }

  // Vertex colour = clean radiance with the shading normal of one triangle
  // that uses the vertex (vertices are not shared between faces).
  void ColorVertices() {
    TriangleMesh& mesh = scene_.mesh_;
    std::vector<int> owner(mesh.vertices.size(), -1);
    for (size_t t = 0; t < mesh.triangles.size(); ++t) {
      for (int k = 0; k < 3; ++k) {
        if (owner[size_t(mesh.triangles[t][k])] < 0) owner[size_t(mesh.triangles[t][k])] = int(t);
      }
    }
    mesh.colors.assign(mesh.vertices.size(), Rgb8{});
    for (size_t v = 0; v < mesh.vertices.size(); ++v) {
      if (owner[v] < 0) continue;
      const size_t t = size_t(owner[v]);
      const int surface = scene_.triangle_surface_[t];
      const Surface& s = scene_.surfaces_[size_t(surface)];
      const Eigen::Isometry3f T = s.T_local_world.cast<float>();
      const Eigen::Vector3f n = internal::ShadingNormal(int(scene_.triangle_normal_kind_[t]), scene_.triangle_normals_[t],
                                                        T * mesh.vertices[v], T.linear().transpose());
      const Eigen::Vector3f radiance = scene_.Radiance(surface, mesh.vertices[v], n);
      auto to8 = [](float x) { return uint8_t(std::lround(std::clamp(x, 0.0f, 1.0f) * 255.0f)); };
      mesh.colors[v] = Rgb8{to8(radiance.x()), to8(radiance.y()), to8(radiance.z())};
    }
  }

  const SceneOptions& options_;
  uint64_t seed_;
  Scene scene_;
  std::vector<Footprint> footprints_;
};

StatusOr<Scene> GenerateScene(const SceneOptions& options, uint64_t seed) {
  TANDEM_RETURN_IF_ERROR(options.Validate());
  return SceneBuilder(options, seed).Build();
}

}  // namespace tandem::render
