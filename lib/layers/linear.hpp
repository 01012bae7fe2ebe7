#pragma once
// Fully connected layer, PyTorch's nn.Linear layout: y (N, out) = act(x (N, in) · W^T + b), W (out, in),
// with an optional fused LeakyReLU. Gradients of W and b are added into; dx is overwritten.
#include <string>

#include "layers/parameter.hpp"

namespace magicvo {

template <typename T>
class Linear {
 public:
  // `name` prefixes the parameters: "fc.0" gives "fc.0.weight" and "fc.0.bias".
  Linear(Context& context, std::string name, size_t in_features, size_t out_features, bool leaky_relu);

  size_t in_features() const { return in_; }
  size_t out_features() const { return out_; }
  Parameter<T>& weight() { return weight_; }
  Parameter<T>& bias() { return bias_; }
  ParameterList<T> parameters() { return {&weight_, &bias_}; }
  // PyTorch's default: weight and bias ~ U(-1/sqrt(in), 1/sqrt(in)).
  void init_default(HostRandom& random);

  // x (N, in) -> y (N, out); any leading shape whose element count is N*in works.
  void forward(const Tensor<T>& x, Tensor<T>& y);
  // dy is consumed (overwritten with the pre-activation gradient); dx may be null.
  void backward(const Tensor<T>& x, const Tensor<T>& y, Tensor<T>& dy, Tensor<T>* dx);

 private:
  size_t rows_of(const Tensor<T>& x, const char* what) const;

  std::string name_;
  size_t in_, out_;
  bool leaky_relu_;
  Parameter<T> weight_, bias_;
};

extern template class Linear<float>;
extern template class Linear<double>;

}  // namespace magicvo
