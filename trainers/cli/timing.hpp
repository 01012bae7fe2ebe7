#pragma once
// Wall-clock timing of device work for the bench commands.
#include <algorithm>
#include <chrono>
#include <limits>

#include "runtime/context.hpp"

namespace magicvo::cli {

// Runs `work` once to warm up (kernel builds, allocations), then `repeats` times, waiting for the
// device after each; returns the best time in seconds.
template <typename Work>
double best_time(Context& context, int repeats, Work&& work) {
  work();
  context.finish();
  double best = std::numeric_limits<double>::infinity();
  for (int i = 0; i < repeats; ++i) {
    const auto start = std::chrono::steady_clock::now();
    work();
    context.finish();
    best = std::min(best, std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count());
  }
  return best;
}

}  // namespace magicvo::cli
