#include "optim/grad_clip.hpp"

#include <algorithm>
#include <cmath>

#include "core/error.hpp"
#include "runtime/elementwise.hpp"
#include "runtime/launch.hpp"

namespace magicvo {

namespace {
constexpr size_t kReduceGroup = 256;  // REDUCE_GROUP of kernels/reduce.cl, where the device allows it
constexpr size_t kMaxGroups = 256;    // fixed per size, so the summation order depends only on n (and the device)
}  // namespace

template <typename T>
double sum_of_squares(const Tensor<T>& tensor) {
  const size_t n = tensor.numel();
  if (n == 0) return 0.0;
  Context& context = tensor.context();
  const size_t group = context.reduction_group(kReduceGroup);
  const size_t groups = std::min(kMaxGroups, (n + group - 1) / group);
  Tensor<T> partial(context, {groups});
  launch(context, context.kernel("reduce", "sum_squares", precision_options<T>() + " -DREDUCE_GROUP=" + std::to_string(group)),
         cl::NDRange(groups * group), cl::NDRange(group), as_int(n), tensor, partial);
  double sum = 0;
  for (T value : partial.download()) sum += double(value);
  return sum;
}

template <typename T>
double global_grad_norm(const ParameterList<T>& parameters) {
  double sum = 0;
  for (const auto* p : parameters) sum += sum_of_squares(p->grad);
  return std::sqrt(sum);
}

template <typename T>
void clip_to_norm(const ParameterList<T>& parameters, double norm, double max_norm) {
  if (!(max_norm > 0)) fail("gradient clipping: max_norm must be positive, got {}", max_norm);
  if (!std::isfinite(norm)) return;  // the caller reports non-finite gradients; scaling would hide them
  const double coefficient = max_norm / (norm + 1e-6);
  if (coefficient < 1.0)
    for (auto* p : parameters) scale(static_cast<T>(coefficient), p->grad, p->grad);
}

template <typename T>
double clip_grad_norm(const ParameterList<T>& parameters, double max_norm) {
  const double norm = global_grad_norm(parameters);
  clip_to_norm(parameters, norm, max_norm);
  return norm;
}

template <typename T>
ParameterList<T> parameters_with_prefix(const ParameterList<T>& parameters, const std::string& prefix) {
  ParameterList<T> selected;
  for (auto* p : parameters)
    if (p->name.compare(0, prefix.size(), prefix) == 0) selected.push_back(p);
  if (selected.empty()) fail("no parameter name starts with '{}'", prefix);
  return selected;
}

#define MAGICVO_INSTANTIATE(T)                                                                      \
  template double sum_of_squares<T>(const Tensor<T>&);                                             \
  template double global_grad_norm<T>(const ParameterList<T>&);                                    \
  template double clip_grad_norm<T>(const ParameterList<T>&, double);                              \
  template void clip_to_norm<T>(const ParameterList<T>&, double, double);                          \
  template ParameterList<T> parameters_with_prefix<T>(const ParameterList<T>&, const std::string&);
MAGICVO_INSTANTIATE(float)
MAGICVO_INSTANTIATE(double)
#undef MAGICVO_INSTANTIATE

}  // namespace magicvo
