#include "layers/parameter.hpp"

#include <algorithm>

#include "core/error.hpp"

namespace magicvo {

template <typename T>
void pack_parameters(const ParameterList<T>& parameters) {
  if (parameters.empty()) return;
  Context& context = parameters.front()->value.context();
  const uint64_t limit = context.info().max_allocation_bytes;
  size_t total = 0;
  for (auto* p : parameters) {
    if (&p->value.context() != &context) fail("pack_parameters: {} is on another context", p->name);
    total += p->value.numel();
  }
  std::vector<std::vector<T>> values;
  std::vector<Shape> shapes;
  for (auto* p : parameters) {
    values.push_back(p->value.download());
    shapes.push_back(p->value.shape());
    p->value = Tensor<T>();
    p->grad = Tensor<T>();
  }
  // After the old buffers are released: the peak stays the model's size.
  context.check_allocation(2 * total * sizeof(T),
                           fmt::format("the packed parameters ({} values and gradients)", total));
  // Arenas of consecutive parameters, each within the largest allocation (every parameter fits one,
  // checked when it was made, so each arena takes at least one).
  for (size_t begin = 0; begin < parameters.size();) {
    size_t end = begin, count = 0;
    while (end < parameters.size() && (count + values[end].size()) * sizeof(T) <= limit)
      count += values[end++].size();
    if (end == begin)  // not reached: Parameter's constructor refuses a tensor over the limit
      fail("pack_parameters: {} does not fit one buffer of {} bytes", parameters[begin]->name, limit);
    const Tensor<T> value_arena(context, {std::max<size_t>(count, 1)}), grad_arena(context, {std::max<size_t>(count, 1)});
    for (size_t i = begin, offset = 0; i < end; offset += values[i].size(), ++i) {
      parameters[i]->value = value_arena.view(offset, shapes[i]);
      parameters[i]->grad = grad_arena.view(offset, shapes[i]);
      if (!values[i].empty()) parameters[i]->value.upload(values[i]);
    }
    begin = end;
  }
}

template <typename T>
std::vector<ParameterRun<T>> contiguous_runs(const ParameterList<T>& parameters) {
  std::vector<ParameterRun<T>> runs;
  for (size_t i = 0; i < parameters.size(); ++i) {
    const Parameter<T>& p = *parameters[i];
    if (p.value.numel() == 0) continue;
    if (!runs.empty()) {
      const Parameter<T>& last = *parameters[runs.back().end - 1];
      if (runs.back().end == i && last.value.followed_by(p.value) && last.grad.followed_by(p.grad)) {
        runs.back().end = i + 1;
        continue;
      }
    }
    runs.push_back({i, i + 1, {}, {}});
  }
  for (auto& run : runs) {
    run.values = parameters[run.begin]->value.span_through(parameters[run.end - 1]->value);
    run.gradients = parameters[run.begin]->grad.span_through(parameters[run.end - 1]->grad);
  }
  return runs;
}

template void pack_parameters<float>(const ParameterList<float>&);
template void pack_parameters<double>(const ParameterList<double>&);
template std::vector<ParameterRun<float>> contiguous_runs<float>(const ParameterList<float>&);
template std::vector<ParameterRun<double>> contiguous_runs<double>(const ParameterList<double>&);

}  // namespace magicvo
