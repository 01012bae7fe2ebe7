#include "test_support.hpp"

#include "core/error.hpp"

namespace magicvo::testing {

std::string error_of(const std::function<void()>& action) {
  try {
    action();
  } catch (const Error& error) {
    return error.what();
  }
  return "";
}

}  // namespace magicvo::testing
