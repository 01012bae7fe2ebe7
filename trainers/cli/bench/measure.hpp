#pragma once
// Host-side measurements shared by the benchmarks: the best time of a job split over the hardware
// threads, and the host's read bandwidth (bench lstm and bench memory).
#include <algorithm>
#include <chrono>
#include <cstddef>
#include <limits>
#include <thread>
#include <vector>

namespace magicvo::cli {

// The best time of `repeats` runs (after one that also faults the pages in) of body(begin, end)
// over 0 .. n, split into equal parts, one per hardware thread.
template <typename Body>
double best_host_time(size_t n, int repeats, Body&& body) {
  const unsigned threads = std::max(1u, std::thread::hardware_concurrency());
  double best = std::numeric_limits<double>::infinity();
  for (int r = 0; r <= repeats; ++r) {
    const auto start = std::chrono::steady_clock::now();
    std::vector<std::thread> pool;
    for (unsigned t = 0; t < threads; ++t) pool.emplace_back([&, t] { body(n * t / threads, n * (t + 1) / threads); });
    for (auto& thread : pool) thread.join();
    const double seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
    if (r > 0) best = std::min(best, seconds);
  }
  return best;
}

// The host's read bandwidth in bytes per second: a sum of squares over `bytes` of floats on every
// hardware thread (STREAM's way; on a CPU device, the limit of a streaming pass).
inline double host_read_bandwidth(size_t bytes, int repeats) {
  const size_t n = bytes / sizeof(float);
  std::vector<float> a(n, 1.0f);
  std::vector<float> sums(std::max(1u, std::thread::hardware_concurrency()));
  const double seconds = best_host_time(n, repeats, [&](size_t begin, size_t end) {
    float s[16] = {};
    for (size_t i = begin; i + 16 <= end; i += 16)
      for (int l = 0; l < 16; ++l) s[l] += a[i + l] * a[i + l];
    sums[begin * sums.size() / n] = s[0];  // kept, so the loop is not optimised away
  });
  return double(n * sizeof(float)) / seconds;
}

}  // namespace magicvo::cli
