#pragma once
// A trainable tensor with its gradient, named as PyTorch names it (`conv1.0.weight`,
// `lstm.weight_ih_l0`), so weights move between this library and PyTorch by name.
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
      : name(std::move(parameter_name)), value(context, shape), grad(context, shape) {}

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

// Told by a backward pass each time it has enqueued the last addition to some parameters'
// gradients, so that data-parallel training can start summing them while backward goes on.
template <typename T>
using GradientsReady = std::function<void(const ParameterList<T>&)>;

}  // namespace magicvo
