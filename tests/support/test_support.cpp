#include "test_support.hpp"

#include <cstdlib>
#include <memory>

#include <Eigen/SVD>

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

Pose orthonormalized(const Pose& pose) {
  const Eigen::JacobiSVD<Eigen::Matrix3d> svd(pose.topLeftCorner<3, 3>(), Eigen::ComputeFullU | Eigen::ComputeFullV);
  Eigen::Matrix3d rotation = svd.matrixU() * svd.matrixV().transpose();
  if (rotation.determinant() < 0) {
    Eigen::Matrix3d u = svd.matrixU();
    u.col(2) *= -1;
    rotation = u * svd.matrixV().transpose();
  }
  Pose out = pose;
  out.topLeftCorner<3, 3>() = rotation;
  return out;
}

}  // namespace magicvo::testing
