// A static 3D kd-tree for exact nearest-neighbour queries on point samples
// (mesh accuracy / completion). Built once; queries are read-only and safe
// from several threads.
#pragma once

#include <cstddef>
#include <cstdint>
#include <limits>
#include <vector>

#include <Eigen/Core>

namespace tandem::eval {

class PointKdTree {
 public:
  struct Neighbor {
    size_t index = std::numeric_limits<size_t>::max();  // into the input points
    float distance = std::numeric_limits<float>::infinity();
  };

  /// Builds over `points` (copied and reordered internally), in
  /// O(n log n); median splits on the widest axis, leaves of a few points.
  explicit PointKdTree(const std::vector<Eigen::Vector3f>& points);

  size_t size() const { return points_.size(); }
  bool empty() const { return points_.empty(); }

  /// The exact nearest input point (index npos, distance inf when empty).
  Neighbor Nearest(const Eigen::Vector3f& query) const;

  /// Distance from each query to its nearest point, computed on
  /// `num_threads` threads (0: all hardware threads).
  std::vector<float> NearestDistances(const std::vector<Eigen::Vector3f>& queries, int num_threads = 0) const;

 private:
  struct Node {
    float split = 0;
    int axis = -1;  // -1: leaf
    uint32_t begin = 0, end = 0;  // leaf: range of points_
    uint32_t left = 0, right = 0;  // inner: children
  };
  uint32_t Build(uint32_t begin, uint32_t end);

  std::vector<Eigen::Vector3f> points_;  // reordered
  std::vector<size_t> original_index_;
  std::vector<Node> nodes_;
};

}  // namespace tandem::eval
