#pragma once
// Gradient checking by central finite differences (after Caffe's checker).
//
// The scalar under test is L = sum_i r_i * y_i for a fixed random r, so dL/dy = r. For each
// checked element theta_j, numeric = (L(theta_j + h) - L(theta_j - h)) / 2h, computed with two
// forward passes on the device, against the analytic gradient from one backward pass with dy = r.
// A point passes when
//   |analytic - numeric| <= relative * max(|analytic|, |numeric|) + absolute + noise,
//   noise = kNoiseFactor * epsilon(T) * sum_i |r_i * y_i| / step,
// the round-off a difference quotient of L in T can carry (the sum is taken at the centre). In
// double the noise is far below the other terms; in float it is what limits the check, and it is
// small for small functions, so a gradient wrong by 5e-3 where the noise allows 1e-4 fails.
// Points whose perturbation moves any LeakyReLU across its kink (an activation's sign differs
// between theta+h, theta and theta-h) are skipped and counted. Randomness (dropout) is replayed
// from the same (seed, offset) in every evaluation, so the function is the same at every point.
#include <functional>
#include <string>
#include <vector>

#include "runtime/tensor.hpp"

namespace magicvo {

// Errors seen on PoCL, in float, were at most 0.44 * epsilon * sum|r y| / h (conv4_1 of the encoder case).
inline constexpr double kNoiseFactor = 4;

template <typename T>
struct GradCheckOptions {
  // Double: h = 1e-6 (central differences of these piecewise-linear or smooth functions are then
  // exact to ~1e-9), 1e-6 relative and absolute. Float (devices without fp64): 1e-2 relative, as
  // Caffe's checker, no absolute floor beyond the round-off bound, h = 1e-3 rather than Caffe's
  // 1e-2 so fewer perturbations cross a kink.
  double step = std::is_same_v<T, double> ? 1e-6 : 1e-3;
  double relative = std::is_same_v<T, double> ? 1e-6 : 1e-2;
  double absolute = std::is_same_v<T, double> ? 1e-6 : 0.0;
  size_t max_points = 24;  // per tensor; tensors this small or smaller are checked everywhere
  uint64_t seed = 1;
};

template <typename T>
struct CheckedTensor {
  std::string name;  // "weight", "input", ...
  Tensor<T> value;   // perturbed in place during the check, restored after
  Tensor<T> grad;    // filled (added into) by backward
};

template <typename T>
struct Differentiable {
  std::string layer;
  std::vector<CheckedTensor<T>> tensors;
  // Computes the output from the current values of the tensors.
  std::function<Tensor<T>()> forward;
  // After a forward pass: adds the gradients for output gradient dy into each tensor's grad.
  std::function<void(const Tensor<T>& dy)> backward;
  // Optional: the signs of every LeakyReLU output of the last forward pass, for kink detection.
  std::function<std::vector<uint8_t>()> activation_signs;
};

// One tensor's verdict. A row whose every point was skipped (each perturbation crossed a kink,
// which happens in float for early layers of a deep stack) shows nothing: it neither passes nor
// fails, and is reported as such.
struct GradCheckRow {
  std::string layer, tensor;
  size_t checked = 0, skipped = 0;
  double max_abs_error = 0, max_rel_error = 0;
  double max_allowed = 0;  // the largest tolerance a point had (its noise term included)
  double max_gradient = 0;  // largest |analytic| seen: the scale the errors are judged against
  bool passed = true;
  bool conclusive() const { return checked > 0; }
};

template <typename T>
std::vector<GradCheckRow> check_gradients(Differentiable<T>& function, const GradCheckOptions<T>& options);

}  // namespace magicvo
