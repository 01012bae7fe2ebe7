#pragma once
// The head: fully connected layers from the LSTM's output to the 6 numbers of a relative pose
// (translation x, y, z, then Euler angles). MagicVO's two, in -> hidden -> LeakyReLU -> 6, named as
// an nn.Sequential(Linear, LeakyReLU, Linear) called `fc` (fc.0.weight, fc.0.bias, fc.2.weight,
// fc.2.bias); with hidden = 0, DeepVO's one, in -> 6 (fc.0.weight, fc.0.bias).
#include <memory>

#include "geometry/pose_geometry.hpp"
#include "layers/linear.hpp"

namespace magicvo {

template <typename T>
class PoseHead final : public Module<T> {
 public:
  static constexpr size_t kPoseSize = magicvo::kPoseSize;
  PoseHead(Context& context, std::string prefix, size_t in_features, size_t hidden);

  void append_state(std::vector<StateTensor<T>>& state) override;
  void init_default(HostRandom& random) override;
  size_t in_features() const { return hidden_layer_ ? hidden_layer_->in_features() : output_layer_.in_features(); }
  using PoseArray = PoseVector;
  // pose = mean + std * (the last layer's output); the identity (0, 1) unless set. Every std must be positive.
  void set_output_standardization(const PoseArray& mean, const PoseArray& std);
  const PoseArray& output_mean() const { return output_mean_; }
  const PoseArray& output_std() const { return output_std_; }

  // (..., in) -> (..., 6)
  Shape output_shape(const Shape& input) const override {
    return output_layer_.output_shape(hidden_layer_ ? hidden_layer_->output_shape(input) : input);
  }
  // Its layers', and between them backward's gradient (dhidden_).
  size_t planned_elements(const Shape& input, bool training) const override {
    if (!hidden_layer_) return output_layer_.planned_elements(input, training);
    const Shape hidden = hidden_layer_->output_shape(input);
    return hidden_layer_->planned_elements(input, training) + output_layer_.planned_elements(hidden, training) +
           (training ? element_count(hidden) : 0);
  }
  const Tensor<T>& forward(const Tensor<T>& x, const Pass& pass) override;
  void backward(Tensor<T>& dpose, Tensor<T>* dx) override;
  void append_activation_signs(std::vector<uint8_t>& signs) const override {
    if (hidden_layer_) hidden_layer_->append_activation_signs(signs);
  }

 private:
  Context* context_;
  std::unique_ptr<Linear<T>> hidden_layer_;  // null without a hidden layer
  Linear<T> output_layer_;
  Tensor<T> dhidden_;
  PoseArray output_mean_{0, 0, 0, 0, 0, 0}, output_std_{1, 1, 1, 1, 1, 1};
  bool standardized_ = false;
  Tensor<T> output_shift_, output_scale_;  // on the device, when standardized_
  void apply_output_affine(Tensor<T>& x, bool add_shift);
};

extern template class PoseHead<float>;
extern template class PoseHead<double>;

}  // namespace magicvo
