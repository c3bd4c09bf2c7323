#include "tandem/eval/point_kdtree.h"

#include <cmath>
#include <random>

#include <gtest/gtest.h>

namespace tandem::eval {
namespace {

std::vector<Eigen::Vector3f> RandomPoints(int n, unsigned seed, float extent) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<float> u(-extent, extent);
  std::vector<Eigen::Vector3f> pts;
  for (int i = 0; i < n; ++i) pts.emplace_back(u(rng), u(rng), 0.1f * u(rng));
  return pts;
}

TEST(PointKdTree, MatchesBruteForce) {
  const auto points = RandomPoints(5000, 1, 2.0f);
  const auto queries = RandomPoints(500, 2, 3.0f);
  const PointKdTree tree(points);
  EXPECT_EQ(tree.size(), points.size());
  for (const Eigen::Vector3f& q : queries) {
    size_t best = 0;
    float best_d = std::numeric_limits<float>::infinity();
    for (size_t i = 0; i < points.size(); ++i) {
      const float d = (points[i] - q).norm();
      if (d < best_d) {
        best_d = d;
        best = i;
      }
    }
    const PointKdTree::Neighbor n = tree.Nearest(q);
    EXPECT_FLOAT_EQ(n.distance, best_d);
    EXPECT_FLOAT_EQ((points[n.index] - q).norm(), best_d);  // ties may pick another index
    (void)best;
  }
}

TEST(PointKdTree, ParallelDistancesEqualSerial) {
  const auto points = RandomPoints(20000, 3, 1.0f);
  const auto queries = RandomPoints(10000, 4, 1.0f);
  const PointKdTree tree(points);
  const std::vector<float> parallel = tree.NearestDistances(queries, 2);
  ASSERT_EQ(parallel.size(), queries.size());
  for (size_t i = 0; i < queries.size(); i += 97) EXPECT_EQ(parallel[i], tree.Nearest(queries[i]).distance);
}

TEST(PointKdTree, EmptyDuplicatesAndExactHits) {
  const PointKdTree empty({});
  EXPECT_TRUE(empty.empty());
  EXPECT_TRUE(std::isinf(empty.Nearest(Eigen::Vector3f::Zero()).distance));
  std::vector<Eigen::Vector3f> same(100, Eigen::Vector3f(1, 2, 3));
  same.push_back(Eigen::Vector3f(5, 5, 5));
  const PointKdTree tree(same);
  EXPECT_EQ(tree.Nearest(Eigen::Vector3f(5, 5, 5)).index, 100u);
  EXPECT_EQ(tree.Nearest(Eigen::Vector3f(5, 5, 5)).distance, 0.0f);
  EXPECT_NEAR(tree.Nearest(Eigen::Vector3f(1, 2, 4)).distance, 1.0f, 1e-6f);
}

}  // namespace
}  // namespace tandem::eval
