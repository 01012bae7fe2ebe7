#pragma once
// A trainable tensor with its gradient, named as PyTorch names it (`conv1.0.weight`,
// `lstm.weight_ih_l0`), so weights move between this library and PyTorch by name.
#include <algorithm>
#include <functional>
#include <string>
#include <vector>

#include "core/random.hpp"
#include "runtime/tensor.hpp"

namespace magicvo {

template <typename T>
struct Parameter {
  std::string name;
  Tensor<T> value;
  Tensor<T> grad;  // same shape; backward passes add into it, the optimizer step reads it

  Parameter() = default;
  Parameter(Context& context, std::string parameter_name, Shape shape)
      : name(std::move(parameter_name)), value(context, fitting(context, name, shape)), grad(context, shape) {}

  // The shape, once a buffer of it is known to fit the device: a refusal names the parameter.
  static const Shape& fitting(const Context& context, const std::string& name, const Shape& shape) {
    check_single_buffer(context, std::max<size_t>(element_count(shape), 1) * sizeof(T),
                        "parameter " + name + " " + shape_string(shape));
    return shape;
  }

  // value ~ N(0, deviation^2), drawn on the host from `random` in element order.
  void init_normal(HostRandom& random, double deviation) {
    std::vector<T> values(value.numel());
    for (auto& v : values) v = static_cast<T>(deviation * random.normal());
    value.upload(values);
  }

  // value ~ U(-bound, bound), drawn on the host from `random` in element order.
  void init_uniform(HostRandom& random, double bound) {
    std::vector<T> values(value.numel());
    for (auto& v : values) v = static_cast<T>(random.uniform(-bound, bound));
    value.upload(values);
  }
};

template <typename T>
using ParameterList = std::vector<Parameter<T>*>;

// Moves the parameters' values and gradients into one buffer each, in list order with no gaps, so
// that a step's passes over every parameter (zeroing the gradients, their sums of squares, the
// optimizer) are one launch each instead of one per tensor. Values are kept, gradients zeroed.
// The old buffers are released before the new ones are allocated (the values wait on the host),
// so the device's peak stays the model's size. Where the whole set is over the device's largest
// allocation (CL_DEVICE_MAX_MEM_ALLOC_SIZE: a quarter of the memory on many GPUs), consecutive
// parameters share buffers of at most that size, each a run of its own (contiguous_runs); one
// parameter over it is refused before anything is allocated, naming it and both sizes.
template <typename T>
void pack_parameters(const ParameterList<T>& parameters);

// A run of consecutive list entries whose values, and whose gradients, follow each other on one
// buffer: after pack_parameters a whole model is one run; separately allocated parameters are one
// run each. `values` and `gradients` span the run.
template <typename T>
struct ParameterRun {
  size_t begin = 0, end = 0;  // list indices
  Tensor<T> values, gradients;
};
template <typename T>
std::vector<ParameterRun<T>> contiguous_runs(const ParameterList<T>& parameters);

// Told by a backward pass each time it has enqueued the last addition to some parameters'
// gradients, so that data-parallel training can start summing them while backward goes on.
template <typename T>
using GradientsReady = std::function<void(const ParameterList<T>&)>;

}  // namespace magicvo
