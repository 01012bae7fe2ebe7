#include "gradcheck/gradcheck.hpp"

#include <algorithm>
#include <cmath>
#include <limits>
#include <numeric>

#include "core/error.hpp"
#include "core/random.hpp"

namespace magicvo {

namespace {

// Which elements of a tensor of `count` to check: all of a small one, else a seeded sample.
std::vector<size_t> points_to_check(size_t count, size_t max_points, HostRandom& random) {
  std::vector<size_t> points(count);
  std::iota(points.begin(), points.end(), size_t(0));
  if (count <= max_points) return points;
  for (size_t i = 0; i < max_points; ++i) std::swap(points[i], points[i + random.below(count - i)]);
  points.resize(max_points);
  std::sort(points.begin(), points.end());
  return points;
}

template <typename T>
double projected(const Tensor<T>& y, const std::vector<T>& r) {
  const auto values = y.download();
  if (values.size() != r.size()) fail("gradient check: output size changed between evaluations");
  double sum = 0;
  for (size_t i = 0; i < values.size(); ++i) sum += double(values[i]) * double(r[i]);
  return sum;
}

}  // namespace

template <typename T>
std::vector<GradCheckRow> check_gradients(Differentiable<T>& f, const GradCheckOptions<T>& options) {
  HostRandom random(options.seed);
  const Tensor<T> y = f.forward();
  const std::vector<uint8_t> center_signs = f.activation_signs ? f.activation_signs() : std::vector<uint8_t>();
  std::vector<T> r(y.numel());
  for (auto& v : r) v = static_cast<T>(random.uniform(-1.0, 1.0));
  // The round-off bound of the difference quotient (see gradcheck.hpp).
  double magnitude = 0;
  {
    const auto values = y.download();
    for (size_t i = 0; i < values.size(); ++i) magnitude += std::abs(double(values[i]) * double(r[i]));
  }
  const double noise = kNoiseFactor * double(std::numeric_limits<T>::epsilon()) * magnitude / options.step;
  Tensor<T> dy = Tensor<T>::from_host(y.context(), y.shape(), r);

  std::vector<std::vector<T>> analytic;
  for (auto& t : f.tensors) t.grad.fill(T(0));
  f.backward(dy);
  for (auto& t : f.tensors) analytic.push_back(t.grad.download());

  std::vector<GradCheckRow> rows;
  for (size_t ti = 0; ti < f.tensors.size(); ++ti) {
    CheckedTensor<T>& t = f.tensors[ti];
    GradCheckRow row{f.layer, t.name};
    const std::vector<T> original = t.value.download();
    for (size_t j : points_to_check(original.size(), options.max_points, random)) {
      Tensor<T> element = t.value.view(j, {1});
      auto evaluate = [&](double delta, std::vector<uint8_t>* signs) {
        element.upload({static_cast<T>(double(original[j]) + delta)});
        const double loss = projected(f.forward(), r);
        if (signs && f.activation_signs) *signs = f.activation_signs();
        return loss;
      };
      std::vector<uint8_t> signs_plus, signs_minus;
      const double plus = evaluate(options.step, &signs_plus);
      const double minus = evaluate(-options.step, &signs_minus);
      element.upload({original[j]});
      if (f.activation_signs && (signs_plus != center_signs || signs_minus != center_signs)) {
        ++row.skipped;
        continue;
      }
      const double numeric = (plus - minus) / (2 * options.step);
      const double exact = analytic[ti][j];
      const double error = std::abs(exact - numeric);
      const double scale = std::max(std::abs(exact), std::abs(numeric));
      const double allowed = options.relative * scale + options.absolute + noise;
      row.max_abs_error = std::max(row.max_abs_error, error);
      row.max_gradient = std::max(row.max_gradient, std::abs(exact));
      row.max_rel_error = std::max(row.max_rel_error, scale > 0 ? error / scale : 0.0);
      row.max_allowed = std::max(row.max_allowed, allowed);
      if (error > allowed) row.passed = false;
      ++row.checked;
    }
    rows.push_back(row);
  }
  f.forward();  // leave the function evaluated at the original values
  return rows;
}

template std::vector<GradCheckRow> check_gradients<float>(Differentiable<float>&, const GradCheckOptions<float>&);
template std::vector<GradCheckRow> check_gradients<double>(Differentiable<double>&, const GradCheckOptions<double>&);

}  // namespace magicvo
