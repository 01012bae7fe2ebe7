#pragma once
// Shared by the test suites: the device under test ($MAGICVO_DEVICE or the default) and helpers.
#include <gtest/gtest.h>

#include <functional>
#include <random>
#include <string>
#include <vector>

#include "core/process.hpp"
#include "runtime/context.hpp"

namespace magicvo::testing {

// Opened once per test process.
inline Context& device() {
  static Context context = Context::open();
  return context;
}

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
