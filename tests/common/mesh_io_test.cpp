#include "tandem/common/mesh.h"

#include <gtest/gtest.h>

#include "tandem/common/io.h"
#include "test_utils.h"

namespace tandem {
namespace {

TriangleMesh Quad() {
  TriangleMesh m;
  m.vertices = {{0, 0, 0}, {1, 0, 0}, {1, 1, 0}, {0, 1, 0}};
  m.colors = {{255, 0, 0}, {0, 255, 0}, {0, 0, 255}, {9, 9, 9}};
  m.triangles = {{0, 1, 2}, {0, 2, 3}};
  return m;
}

TEST(MeshIoTest, BinaryPlyRoundTrip) {
  const std::string dir = testing::MakeTempDir("mesh_test");
  const TriangleMesh m = Quad();
  EXPECT_DOUBLE_EQ(m.SurfaceArea(), 1.0);
  ASSERT_TRUE(WritePly(dir + "/q.ply", m).ok());
  auto back = ReadPly(dir + "/q.ply");
  ASSERT_TRUE(back.ok()) << back.status().ToString();
  ASSERT_EQ(back->vertices.size(), 4u);
  ASSERT_EQ(back->triangles.size(), 2u);
  EXPECT_EQ(back->triangles[1], Eigen::Vector3i(0, 2, 3));
  EXPECT_EQ(back->colors[2].b, 255);
  EXPECT_EQ(back->vertices[2], Eigen::Vector3f(1, 1, 0));
}

TEST(MeshIoTest, AsciiPlyWithQuadsIsTriangulated) {
  const std::string dir = testing::MakeTempDir("mesh_test");
  ASSERT_TRUE(WriteFile(dir + "/a.ply",
                        "ply\nformat ascii 1.0\nelement vertex 4\nproperty double x\nproperty double y\n"
                        "property double z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n"
                        "0 0 0\n1 0 0\n1 1 0\n0 1 0\n4 0 1 2 3\n")
                  .ok());
  auto m = ReadPly(dir + "/a.ply");
  ASSERT_TRUE(m.ok()) << m.status().ToString();
  EXPECT_EQ(m->triangles.size(), 2u);
  EXPECT_TRUE(m->colors.empty());
}

TEST(MeshIoTest, CorruptPlyIsAnError) {
  const std::string dir = testing::MakeTempDir("mesh_test");
  ASSERT_TRUE(WritePly(dir + "/q.ply", Quad()).ok());
  auto bytes = ReadFile(dir + "/q.ply");
  ASSERT_TRUE(bytes.ok());
  ASSERT_TRUE(WriteFile(dir + "/t.ply", bytes->substr(0, bytes->size() - 10)).ok());
  auto t = ReadPly(dir + "/t.ply");
  EXPECT_EQ(t.status().code(), StatusCode::kDataLoss);
  EXPECT_NE(t.status().message().find("truncated"), std::string::npos) << t.status().message();
  TriangleMesh bad = Quad();
  bad.triangles.push_back({0, 1, 7});
  EXPECT_FALSE(WritePly(dir + "/b.ply", bad).ok());
  EXPECT_EQ(ReadPly(dir + "/none.ply").status().code(), StatusCode::kNotFound);
}

TEST(MeshIoTest, ObjHasVerticesAndFaces) {
  const std::string dir = testing::MakeTempDir("mesh_test");
  ASSERT_TRUE(WriteObj(dir + "/q.obj", Quad()).ok());
  auto text = ReadFile(dir + "/q.obj");
  ASSERT_TRUE(text.ok());
  EXPECT_NE(text->find("v 1.000000 1.000000 0.000000 0.0000 0.0000 1.0000"), std::string::npos);
  EXPECT_NE(text->find("f 1 3 4"), std::string::npos);
}

TEST(MeshIoTest, AppendShiftsIndices) {
  TriangleMesh a = Quad();
  a.Append(Quad());
  EXPECT_EQ(a.vertices.size(), 8u);
  EXPECT_EQ(a.triangles[3], Eigen::Vector3i(4, 6, 7));
  EXPECT_TRUE(a.Validate().ok());
}

}  // namespace
}  // namespace tandem
