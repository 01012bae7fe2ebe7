#pragma once
// Shared by the test suites: the device under test ($MAGICVO_DEVICE or the default) and helpers.
#include <gtest/gtest.h>

#include <functional>
#include <random>
#include <string>
#include <vector>

#include "core/process.hpp"
#include "geometry/pose_geometry.hpp"
#include "runtime/context.hpp"

namespace magicvo::testing {

// Opened once per test process, on first use, and closed (its queue drained) by a global test
// environment before main returns: closing it in a static destructor raced PoCL's kernel compiler
// against LLVM's own static destructors (see Teardown.* in test_runtime.cpp).
Context& device();

// MAGICVO_REQUIRE_FULL=1 (CI sets it): a test whose prerequisite is missing (PyTorch, fp64,
// ../shared) fails instead of skipping.
bool full_run_required();


template <typename T>
std::vector<T> random_values(size_t count, uint32_t seed, T low = T(-1), T high = T(1)) {
  std::mt19937 generator(seed);
  std::uniform_real_distribution<double> distribution(low, high);
  std::vector<T> values(count);
  for (auto& v : values) v = static_cast<T>(distribution(generator));
  return values;
}

// The message of the magicvo::Error that `action` throws, or "" when it throws none.
std::string error_of(const std::function<void()>& action);

using magicvo::run_command;

}  // namespace magicvo::testing

// Skips the test (or fails it, under MAGICVO_REQUIRE_FULL=1) when `condition` does not hold.
#define MAGICVO_REQUIRE(condition, reason)                                                        \
  do {                                                                                            \
    if (!(condition)) {                                                                           \
      if (::magicvo::testing::full_run_required()) FAIL() << "MAGICVO_REQUIRE_FULL=1: " << reason; \
      GTEST_SKIP() << reason;                                                                     \
    }                                                                                             \
  } while (0)

namespace magicvo::testing {

// The pose with its 3x3 part replaced by the nearest rotation (SVD). KITTI's files print rotations
// to 7 digits, slightly off orthonormal; Euler angles can only describe true rotations.
Pose orthonormalized(const Pose& pose);

}  // namespace magicvo::testing
