#include "tandem/render/scene.h"

#include <cmath>

#include <gtest/gtest.h>

namespace tandem::render {
namespace {

TEST(renderScene, SameSeedSameSceneDifferentSeedDifferentScene) {
  const SceneOptions options;
  const StatusOr<Scene> a = GenerateScene(options, 17);
  const StatusOr<Scene> b = GenerateScene(options, 17);
  const StatusOr<Scene> c = GenerateScene(options, 18);
  ASSERT_TRUE(a.ok() && b.ok() && c.ok());
  ASSERT_EQ(a->mesh().vertices.size(), b->mesh().vertices.size());
  for (size_t i = 0; i < a->mesh().vertices.size(); ++i) ASSERT_EQ(a->mesh().vertices[i], b->mesh().vertices[i]);
  EXPECT_EQ(a->mesh().triangles, b->mesh().triangles);
  EXPECT_NE(a->room_size_m(), c->room_size_m());
}

TEST(renderScene, RoomObjectsAndMeshAreConsistent) {
  SceneOptions options;
  for (uint64_t seed = 0; seed < 8; ++seed) {
    const StatusOr<Scene> scene = GenerateScene(options, seed);
    ASSERT_TRUE(scene.ok());
    const Eigen::Vector3d& L = scene->room_size_m();
    for (int k = 0; k < 3; ++k) {
      EXPECT_GE(L[k], options.room_min_size_m[k]);
      EXPECT_LE(L[k], options.room_max_size_m[k]);
    }
    // Placement may drop an object that finds no room; most must fit.
    EXPECT_GE(int(scene->objects().size()), options.min_objects - 2) << "seed " << seed;
    EXPECT_LE(int(scene->objects().size()), options.max_objects);
    EXPECT_GE(scene->lights().size(), size_t(options.min_lights));
    EXPECT_LE(scene->lights().size(), size_t(options.max_lights));
    const TriangleMesh& mesh = scene->mesh();
    ASSERT_TRUE(mesh.Validate().ok()) << mesh.Validate().ToString();
    EXPECT_EQ(mesh.colors.size(), mesh.vertices.size());
    ASSERT_EQ(scene->triangle_surface().size(), mesh.triangles.size());
    ASSERT_EQ(scene->triangle_normals().size(), mesh.triangles.size());
    // Room surface area is part of the mesh (floor + ceiling + walls).
    const double room_area = 2 * (L.x() * L.y() + L.x() * L.z() + L.y() * L.z());
    EXPECT_GT(mesh.SurfaceArea(), room_area);
    // Objects keep out of the camera band.
    const CameraRegion& region = scene->camera_region();
    for (int i = 0; i < 360; ++i) {
      const double t = 2 * M_PI * i / 360;
      for (double z : {region.min_height_m, region.max_height_m}) {
        const Eigen::Vector3d p(region.center.x() + region.semi_axes_m.x() * std::cos(t),
                                region.center.y() + region.semi_axes_m.y() * std::sin(t), z);
        EXPECT_GT(scene->Clearance(p), region.half_width_m + 0.3) << "seed " << seed;
      }
    }
  }
}

TEST(renderScene, ObjectKindsAndTiltsOccur) {
  int boxes = 0, cylinders = 0, spheres = 0, tilted = 0;
  for (uint64_t seed = 0; seed < 10; ++seed) {
    const StatusOr<Scene> scene = GenerateScene(SceneOptions{}, seed);
    ASSERT_TRUE(scene.ok());
    for (const SceneObject& o : scene->objects()) {
      boxes += o.type == PrimitiveType::kBox;
      cylinders += o.type == PrimitiveType::kCylinder;
      spheres += o.type == PrimitiveType::kSphere;
      const Eigen::Vector3d up = o.T_world_object.rotation().col(2);
      if (o.type == PrimitiveType::kBox && std::abs(up.z()) < 0.99 && std::abs(up.z()) > 0.01) ++tilted;
    }
  }
  EXPECT_GT(boxes, 0);
  EXPECT_GT(cylinders, 0);
  EXPECT_GT(spheres, 0);
  EXPECT_GT(tilted, 0);
}

TEST(renderScene, ClearanceAndSignedDistance) {
  const StatusOr<Scene> scene = GenerateScene(SceneOptions{}, 3);
  ASSERT_TRUE(scene.ok());
  const Eigen::Vector3d& L = scene->room_size_m();
  EXPECT_NEAR(scene->Clearance(Eigen::Vector3d(L.x() / 2, L.y() / 2, 0.01)), 0.01, 1e-9);  // above the floor
  EXPECT_LT(scene->Clearance(Eigen::Vector3d(-0.1, 1, 1)), 0.0);                           // outside the room
  SceneObject sphere;
  sphere.type = PrimitiveType::kSphere;
  sphere.half_extents_m = Eigen::Vector3d::Constant(0.5);
  sphere.T_world_object = SE3(Eigen::Quaterniond::Identity(), Eigen::Vector3d(1, 2, 3));
  EXPECT_NEAR(ObjectSignedDistance(sphere, Eigen::Vector3d(1, 2, 4)), 0.5, 1e-12);
  EXPECT_NEAR(ObjectSignedDistance(sphere, Eigen::Vector3d(1, 2, 3)), -0.5, 1e-12);
  SceneObject box;
  box.half_extents_m = Eigen::Vector3d(1, 2, 3);
  EXPECT_NEAR(ObjectSignedDistance(box, Eigen::Vector3d(2, 0, 0)), 1.0, 1e-12);
  EXPECT_NEAR(ObjectSignedDistance(box, Eigen::Vector3d(0, 0, 0)), -1.0, 1e-12);
}

TEST(renderScene, ValidateNamesTheField) {
  SceneOptions o;
  o.max_objects = 2;
  o.min_objects = 5;
  Status s = o.Validate();
  EXPECT_FALSE(s.ok());
  EXPECT_NE(s.message().find("min_objects"), std::string::npos) << s.message();
  o = SceneOptions{};
  o.curved_segments = 3;
  s = o.Validate();
  EXPECT_NE(s.message().find("curved_segments"), std::string::npos) << s.message();
  o = SceneOptions{};
  o.room_max_size_m.z() = 1.0;
  EXPECT_NE(o.Validate().message().find("room_"), std::string::npos);
  EXPECT_FALSE(GenerateScene(o, 1).ok());
  EXPECT_TRUE(SceneOptions{}.Validate().ok());
}

}  // namespace
}  // namespace tandem::render
