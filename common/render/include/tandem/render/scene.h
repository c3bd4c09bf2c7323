// Procedural indoor scenes: a room with furniture-like objects, procedural
// solid materials and point lights, drawn deterministically from a seed.
//
// World frame: z up, the floor is z = 0 and the room spans
// [0, size.x] x [0, size.y] x [0, size.z] metres. The triangle mesh built
// here is exactly the geometry the Renderer rasterises.
#pragma once

#include <cstdint>
#include <vector>

#include <Eigen/Core>

#include "tandem/common/geometry.h"
#include "tandem/common/mesh.h"
#include "tandem/common/status.h"
#include "tandem/render/material.h"

namespace tandem::render {

/// Scene generation parameters. Sizes in metres.
struct SceneOptions {
  Eigen::Vector3d room_min_size_m{4.0, 4.0, 2.5};  ///< lower bounds of length, width, height
  Eigen::Vector3d room_max_size_m{8.0, 8.0, 3.2};  ///< upper bounds
  int min_objects = 6;                             ///< objects drawn uniformly in [min, max]
  int max_objects = 15;
  double object_min_size_m = 0.25;  ///< smallest object extent (diameter / side)
  double object_max_size_m = 1.2;   ///< largest horizontal object extent
  int min_lights = 1;               ///< point lights near the ceiling, in [min, max]
  int max_lights = 3;
  int curved_segments = 48;         ///< segments around cylinders and spheres (>= 8)
  double room_cell_m = 0.5;         ///< floor/wall/ceiling tessellation cell size
  double path_clearance_m = 0.5;    ///< horizontal gap between objects and the camera band

  /// Ok, or InvalidArgument naming the first bad field.
  Status Validate() const;
};

enum class PrimitiveType { kBox, kCylinder, kSphere };

/// One object. Its local frame is centred on the object; a cylinder's axis
/// is the local z axis.
struct SceneObject {
  PrimitiveType type = PrimitiveType::kBox;
  SE3 T_world_object;
  /// Box: half side lengths; cylinder: (radius, radius, half height);
  /// sphere: (radius, radius, radius).
  Eigen::Vector3d half_extents_m = Eigen::Vector3d::Constant(0.5);
  Material material;
};

/// Isotropic point light; irradiance at distance d is
/// intensity * cos(theta) / (1 + (d / falloff_m)^2).
struct PointLight {
  Eigen::Vector3d position_world = Eigen::Vector3d::Zero();
  double intensity = 1.0;
  double falloff_m = 2.5;
};

/// Where the camera may go: a horizontal band of half width `half_width_m`
/// around the ellipse centre + (a cos t, b sin t), between two heights.
/// Objects keep out of it (plus SceneOptions::path_clearance_m).
struct CameraRegion {
  Eigen::Vector2d center = Eigen::Vector2d::Zero();
  Eigen::Vector2d semi_axes_m = Eigen::Vector2d::Ones();
  double half_width_m = 0.15;
  double min_height_m = 1.15;
  double max_height_m = 1.65;
};

/// How the renderer computes the shading normal of a surface.
enum class NormalKind : uint8_t {
  kFlat,          ///< the triangle's normal
  kSphere,        ///< normalised local position (smooth sphere)
  kCylinderSide,  ///< normalised local (x, y, 0) (smooth cylinder side)
};

/// A textured surface: the room's six faces are one each, every object is one.
struct Surface {
  Material material;
  SE3 T_local_world;  ///< world -> the frame the solid texture is evaluated in
};

/// A generated scene: room, objects, lights and the triangle mesh.
class Scene {
 public:
  const Eigen::Vector3d& room_size_m() const { return room_size_m_; }
  const std::vector<SceneObject>& objects() const { return objects_; }
  const std::vector<PointLight>& lights() const { return lights_; }
  /// Ambient irradiance (same units as light intensity).
  double ambient() const { return ambient_; }
  const CameraRegion& camera_region() const { return camera_region_; }

  /// World-frame mesh with vertex colours (clean, unit-exposure radiance).
  /// Room faces have normals pointing into the room, objects outwards;
  /// triangles are counter-clockwise seen from the normal side.
  const TriangleMesh& mesh() const { return mesh_; }
  const std::vector<Surface>& surfaces() const { return surfaces_; }
  /// Per triangle of mesh(): index into surfaces() ...
  const std::vector<int>& triangle_surface() const { return triangle_surface_; }
  /// ... its shading normal kind, and its unit geometric normal (world).
  const std::vector<NormalKind>& triangle_normal_kind() const { return triangle_normal_kind_; }
  const std::vector<Eigen::Vector3f>& triangle_normals() const { return triangle_normals_; }

  /// Distance (m) from a world point to the nearest room face or object
  /// surface; negative outside the room or inside an object.
  double Clearance(const Eigen::Vector3d& p_world) const;

  /// Clean linear radiance (albedo times irradiance; 1 = white at unit
  /// exposure) of a surface point with world normal n_world.
  Eigen::Vector3f Radiance(int surface, const Eigen::Vector3f& p_world, const Eigen::Vector3f& n_world) const;

 private:
  friend class SceneBuilder;
  Eigen::Vector3d room_size_m_ = Eigen::Vector3d::Ones();
  std::vector<SceneObject> objects_;
  std::vector<PointLight> lights_;
  double ambient_ = 0.3;
  CameraRegion camera_region_;
  TriangleMesh mesh_;
  std::vector<Surface> surfaces_;
  std::vector<int> triangle_surface_;
  std::vector<NormalKind> triangle_normal_kind_;
  std::vector<Eigen::Vector3f> triangle_normals_;
};

/// Draws a scene from the seed (the same seed gives the same scene on every
/// platform). Fails only on invalid options.
StatusOr<Scene> GenerateScene(const SceneOptions& options, uint64_t seed);

/// Signed distance from a world point to an object's surface (exact
/// for boxes and spheres, the analytic cylinder for cylinders).
double ObjectSignedDistance(const SceneObject& object, const Eigen::Vector3d& p_world);

}  // namespace tandem::render
