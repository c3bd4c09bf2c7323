// ParallelFor: splits [0, n) into contiguous chunks run on worker threads.
#pragma once

#include <algorithm>
#include <cstddef>
#include <thread>
#include <vector>

namespace tandem {

/// Number of threads to use when the caller asks for 0 ("all").
inline int ResolveThreads(int requested) {
  if (requested > 0) return requested;
  const unsigned hw = std::thread::hardware_concurrency();
  return hw == 0 ? 1 : static_cast<int>(hw);
}

/// Calls fn(begin, end) on disjoint chunks covering [0, n); the calling
/// thread runs one chunk itself. `min_chunk` keeps tiny ranges on one thread.
template <typename Fn>
void ParallelFor(size_t n, int num_threads, Fn&& fn, size_t min_chunk = 1) {
  if (n == 0) return;
  size_t threads = static_cast<size_t>(ResolveThreads(num_threads));
  threads = std::max<size_t>(1, std::min(threads, (n + min_chunk - 1) / std::max<size_t>(min_chunk, 1)));
  if (threads == 1) {
    fn(size_t{0}, n);
    return;
  }
  std::vector<std::thread> workers;
  workers.reserve(threads - 1);
  const size_t chunk = (n + threads - 1) / threads;
  for (size_t t = 1; t < threads; ++t) {
    const size_t b = t * chunk, e = std::min(n, b + chunk);
    if (b >= e) break;
    workers.emplace_back([&fn, b, e] { fn(b, e); });
  }
  fn(size_t{0}, std::min(n, chunk));
  for (std::thread& w : workers) w.join();
}

}  // namespace tandem
