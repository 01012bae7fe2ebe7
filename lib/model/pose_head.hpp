#pragma once
// The head: two fully connected layers from the Bi-LSTM's output to the 6 numbers of a relative
// pose, in -> hidden -> LeakyReLU -> 6 (translation x, y, z, then Euler angles). Parameter names
// follow an nn.Sequential(Linear, LeakyReLU, Linear) called `fc`: fc.0.weight, fc.0.bias,
// fc.2.weight, fc.2.bias.
#include "geometry/pose_geometry.hpp"
#include "layers/linear.hpp"

namespace magicvo {

template <typename T>
class PoseHead {
 public:
  static constexpr size_t kPoseSize = magicvo::kPoseSize;
  PoseHead(Context& context, std::string prefix, size_t in_features, size_t hidden);

  ParameterList<T> parameters();
  void init_default(HostRandom& random);
  size_t in_features() const { return first_.in_features(); }
  using PoseArray = PoseVector;
  // pose = mean + std * fc.2(...); the identity (0, 1) unless set. Every std must be positive.
  void set_output_standardization(const PoseArray& mean, const PoseArray& std);
  const PoseArray& output_mean() const { return output_mean_; }
  const PoseArray& output_std() const { return output_std_; }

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
  PoseArray output_mean_{0, 0, 0, 0, 0, 0}, output_std_{1, 1, 1, 1, 1, 1};
  bool standardized_ = false;
  Tensor<T> output_shift_, output_scale_;  // on the device, when standardized_
  void apply_output_affine(Tensor<T>& x, bool add_shift);
};

extern template class PoseHead<float>;
extern template class PoseHead<double>;

}  // namespace magicvo
