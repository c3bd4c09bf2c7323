// A minimal parallel-for over contiguous index chunks (std::thread).
#pragma once

#include <algorithm>
#include <cstddef>
#include <thread>
#include <vector>

namespace tandem::eval::internal {

/// Runs body(begin, end) over [0, n) split into contiguous chunks on
/// `num_threads` threads (0: all hardware threads); small n runs inline.
template <typename Body>
void ParallelForChunks(size_t n, int num_threads, const Body& body) {
  size_t threads = num_threads > 0 ? size_t(num_threads) : std::max(1u, std::thread::hardware_concurrency());
  threads = std::min(threads, std::max<size_t>(1, n / 1024));
  if (threads <= 1) {
    body(size_t(0), n);
    return;
  }
  std::vector<std::thread> workers;
  const size_t chunk = (n + threads - 1) / threads;
  for (size_t t = 0; t < threads; ++t) {
    const size_t b = t * chunk, e = std::min(n, b + chunk);
    if (b >= e) break;
    workers.emplace_back([&body, b, e] { body(b, e); });
  }
  for (std::thread& w : workers) w.join();
}

}  // namespace tandem::eval::internal
