#include "tandem/eval/point_kdtree.h"

#include <algorithm>
#include <cmath>
#include <numeric>

#include "tandem/eval/internal/parallel.h"

namespace tandem::eval {
namespace {
constexpr uint32_t kLeafSize = 8;
}  // namespace

PointKdTree::PointKdTree(const std::vector<Eigen::Vector3f>& points) : points_(points) {
  original_index_.resize(points_.size());
  std::iota(original_index_.begin(), original_index_.end(), size_t(0));
  if (points_.empty()) return;
  nodes_.reserve(2 * (points_.size() / kLeafSize + 1));
  Build(0, uint32_t(points_.size()));
}

uint32_t PointKdTree::Build(uint32_t begin, uint32_t end) {
  const uint32_t id = uint32_t(nodes_.size());
  nodes_.emplace_back();
  if (end - begin <= kLeafSize) {
    nodes_[id].begin = begin;
    nodes_[id].end = end;
    return id;
  }
  Eigen::Vector3f lo = points_[begin], hi = points_[begin];
  for (uint32_t i = begin + 1; i < end; ++i) {
    lo = lo.cwiseMin(points_[i]);
    hi = hi.cwiseMax(points_[i]);
  }
  int axis = 0;
  (hi - lo).maxCoeff(&axis);
  const uint32_t mid = begin + (end - begin) / 2;
  // Sort an index permutation so points and their original indices move together.
  std::vector<uint32_t> order(end - begin);
  std::iota(order.begin(), order.end(), begin);
  std::nth_element(order.begin(), order.begin() + (mid - begin), order.end(),
                   [&](uint32_t a, uint32_t b) { return points_[a][axis] < points_[b][axis]; });
  std::vector<Eigen::Vector3f> p(order.size());
  std::vector<size_t> idx(order.size());
  for (size_t k = 0; k < order.size(); ++k) {
    p[k] = points_[order[k]];
    idx[k] = original_index_[order[k]];
  }
  std::copy(p.begin(), p.end(), points_.begin() + begin);
  std::copy(idx.begin(), idx.end(), original_index_.begin() + begin);

  const float split = points_[mid][axis];
  const uint32_t left = Build(begin, mid);
  const uint32_t right = Build(mid, end);
  Node& node = nodes_[id];
  node.axis = axis;
  node.split = split;
  node.left = left;
  node.right = right;
  return id;
}

PointKdTree::Neighbor PointKdTree::Nearest(const Eigen::Vector3f& query) const {
  Neighbor best;
  if (points_.empty()) return best;
  float best_sq = std::numeric_limits<float>::infinity();
  size_t best_pos = 0;
  // Explicit stack of (node, squared distance lower bound to its cell side).
  struct Item {
    uint32_t node;
    float bound_sq;
  };
  Item stack[128];
  int top = 0;
  stack[top++] = {0, 0.0f};
  while (top > 0) {
    const Item item = stack[--top];
    if (item.bound_sq >= best_sq) continue;
    const Node& node = nodes_[item.node];
    if (node.axis < 0) {
      for (uint32_t i = node.begin; i < node.end; ++i) {
        const float d = (points_[i] - query).squaredNorm();
        if (d < best_sq) {
          best_sq = d;
          best_pos = i;
        }
      }
      continue;
    }
    const float diff = query[node.axis] - node.split;
    const uint32_t near = diff < 0 ? node.left : node.right;
    const uint32_t far = diff < 0 ? node.right : node.left;
    // Far side first on the stack so the near side is searched first.
    stack[top++] = {far, std::max(item.bound_sq, diff * diff)};
    stack[top++] = {near, item.bound_sq};
  }
  best.index = original_index_[best_pos];
  best.distance = std::sqrt(best_sq);
  return best;
}

std::vector<float> PointKdTree::NearestDistances(const std::vector<Eigen::Vector3f>& queries, int num_threads) const {
  std::vector<float> out(queries.size(), std::numeric_limits<float>::infinity());
  if (points_.empty()) return out;
  internal::ParallelForChunks(queries.size(), num_threads, [&](size_t b, size_t e) {
    for (size_t i = b; i < e; ++i) out[i] = Nearest(queries[i]).distance;
  });
  return out;
}

}  // namespace tandem::eval
