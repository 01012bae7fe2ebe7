#include "test_support.hpp"

#include <cstdlib>
#include <memory>

#include "core/error.hpp"

namespace magicvo::testing {

namespace {

std::unique_ptr<Context>& device_slot() {
  static std::unique_ptr<Context> context;
  return context;
}

class CloseTheDevice : public ::testing::Environment {
 public:
  void TearDown() override { device_slot().reset(); }
};

const auto* const close_the_device = ::testing::AddGlobalTestEnvironment(new CloseTheDevice);

}  // namespace

Context& device() {
  auto& context = device_slot();
  if (!context) context = std::make_unique<Context>(Context::open());
  return *context;
}

bool full_run_required() {
  const char* value = std::getenv("MAGICVO_REQUIRE_FULL");
  return value && std::string(value) == "1";
}

std::string error_of(const std::function<void()>& action) {
  try {
    action();
  } catch (const Error& error) {
    return error.what();
  }
  return "";
}

}  // namespace magicvo::testing
