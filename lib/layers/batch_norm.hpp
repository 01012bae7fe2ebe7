#pragma once
// Batch normalisation, nn.BatchNorm2d's (and, on (N, C) input, nn.BatchNorm1d's) rules: per channel,
// y = gamma * (x - mean) / sqrt(var + eps) + beta, with the batch's mean and biased variance in
// training, the running ones in evaluation; the running statistics move by `momentum` towards the
// batch's (variance unbiased) at every training pass. An optional LeakyReLU follows, fused
// (FlowNetS-BN's conv -> BN -> LeakyReLU). Parameters `<name>.weight` (gamma, init 1) and
// `<name>.bias` (beta, 0); buffers `<name>.running_mean` (0) and `<name>.running_var` (1), as
// PyTorch's state_dict names them (its num_batches_tracked counts passes and matters only for
// momentum=None, which is not offered). Kernels: kernels/batch_norm.cl, deterministic.
#include <string>

#include "layers/module.hpp"

namespace magicvo {

template <typename T>
class BatchNorm final : public Module<T> {
 public:
  static constexpr double kDefaultEps = 1e-5, kDefaultMomentum = 0.1;  // PyTorch's
  BatchNorm(Context& context, std::string name, size_t channels, bool leaky_relu, double eps = kDefaultEps,
            double momentum = kDefaultMomentum);

  size_t channels() const { return channels_; }
  Parameter<T>& weight() { return weight_; }
  Parameter<T>& bias() { return bias_; }
  Tensor<T>& running_mean() { return running_mean_; }
  Tensor<T>& running_var() { return running_var_; }

  Shape output_shape(const Shape& input) const override;  // (N, C, ...) unchanged
  size_t planned_elements(const Shape& input, bool) const override { return element_count(input); }  // y
  const Tensor<T>& forward(const Tensor<T>& x, const Pass& pass) override;
  // In the mode of the last forward; dy is overwritten with the gradient before the activation.
  void backward(Tensor<T>& dy, Tensor<T>* dx) override;
  void append_state(std::vector<StateTensor<T>>& state) override;
  // PyTorch's reset: gamma 1, beta 0, running mean 0 and variance 1 (nothing is drawn).
  void init_default(HostRandom& random) override;
  void append_activation_signs(std::vector<uint8_t>& signs) const override {
    if (leaky_relu_) append_signs(y_, signs);
  }

 private:
  std::string options() const;
  size_t inner_of(const Shape& shape) const;

  Context* context_;
  std::string name_;
  size_t channels_;
  bool leaky_relu_;
  double eps_, momentum_;
  Parameter<T> weight_, bias_;
  Tensor<T> running_mean_, running_var_;
  Tensor<T> x_, y_;
  Tensor<T> batch_mean_, batch_var_, sums_;  // the last training pass's statistics; backward's sums
  bool trained_pass_ = false;                // the last forward's mode
};

extern template class BatchNorm<float>;
extern template class BatchNorm<double>;

}  // namespace magicvo
