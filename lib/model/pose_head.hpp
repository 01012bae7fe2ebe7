#pragma once
// The head: two fully connected layers from the Bi-LSTM's output to the 6 numbers of a relative
// pose, in -> hidden -> LeakyReLU -> 6 (translation x, y, z, then Euler angles). Parameter names
// follow an nn.Sequential(Linear, LeakyReLU, Linear) called `fc`: fc.0.weight, fc.0.bias,
// fc.2.weight, fc.2.bias.
#include "layers/linear.hpp"

namespace magicvo {

template <typename T>
class PoseHead {
 public:
  static constexpr size_t kPoseSize = 6;
  PoseHead(Context& context, std::string prefix, size_t in_features, size_t hidden);

  ParameterList<T> parameters();
  void init_default(HostRandom& random);
  size_t in_features() const { return first_.in_features(); }

  // x (N, in) -> (N, 6), valid until the next forward.
  const Tensor<T>& forward(const Tensor<T>& x);
  // From the pose gradient (consumed): adds the parameter gradients, writes dx (N, in) when non-null.
  void backward(Tensor<T>& dpose, Tensor<T>* dx);
  // The LeakyReLU layer's output of the last forward.
  const Tensor<T>& hidden() const { return hidden_; }

 private:
  Context* context_;
  Linear<T> first_, second_;
  Tensor<T> input_, hidden_, pose_, dhidden_;
};

extern template class PoseHead<float>;
extern template class PoseHead<double>;

}  // namespace magicvo
