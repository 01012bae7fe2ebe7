#pragma once
// Fully connected layer, PyTorch's nn.Linear layout: y (N, out) = act(x (N, in) · W^T + b), W (out, in),
// with an optional fused LeakyReLU. A module (layers/module.hpp).
#include <string>

#include "layers/module.hpp"

namespace magicvo {

template <typename T>
class Linear final : public Module<T> {
 public:
  // `name` prefixes the parameters: "fc.0" gives "fc.0.weight" and "fc.0.bias".
  Linear(Context& context, std::string name, size_t in_features, size_t out_features, bool leaky_relu);

  size_t in_features() const { return in_; }
  size_t out_features() const { return out_; }
  Parameter<T>& weight() { return weight_; }
  Parameter<T>& bias() { return bias_; }
  void append_state(std::vector<StateTensor<T>>& state) override {
    append_parameter(state, weight_);
    append_parameter(state, bias_);
  }
  // PyTorch's default: weight and bias ~ U(-1/sqrt(in), 1/sqrt(in)).
  void init_default(HostRandom& random) override;

  // (..., in) -> (..., out): the leading axes are kept, the last one must be `in`.
  Shape output_shape(const Shape& input) const override;
  size_t planned_elements(const Shape& input, bool) const override { return element_count(output_shape(input)); }  // y
  const Tensor<T>& forward(const Tensor<T>& x, const Pass& pass) override;
  // dy is overwritten with the pre-activation gradient.
  void backward(Tensor<T>& dy, Tensor<T>* dx) override;
  void append_activation_signs(std::vector<uint8_t>& signs) const override {
    if (leaky_relu_) append_signs(y_, signs);
  }
  // The last forward's output, for a composite that finishes it in place (the pose head's affine,
  // on a layer without activation, whose backward does not read it).
  Tensor<T>& output() { return y_; }

 private:
  size_t rows_of(const Tensor<T>& x, const char* what) const;

  std::string name_;
  size_t in_, out_;
  bool leaky_relu_;
  Parameter<T> weight_, bias_;
  Tensor<T> x_, y_;  // the last forward's input (a view of the caller's) and output
};

extern template class Linear<float>;
extern template class Linear<double>;

}  // namespace magicvo
