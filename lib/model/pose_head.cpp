#include "model/pose_head.hpp"

#include <cmath>

#include "core/error.hpp"
#include "runtime/launch.hpp"

namespace magicvo {

template <typename T>
PoseHead<T>::PoseHead(Context& context, std::string prefix, size_t in_features, size_t hidden)
    : context_(&context),
      hidden_layer_(hidden ? std::make_unique<Linear<T>>(context, prefix + ".0", in_features, hidden, /*leaky_relu=*/true)
                           : nullptr),
      output_layer_(context, prefix + (hidden ? ".2" : ".0"), hidden ? hidden : in_features, kPoseSize,
                    /*leaky_relu=*/false) {}

template <typename T>
void PoseHead<T>::append_state(std::vector<StateTensor<T>>& state) {
  if (hidden_layer_) hidden_layer_->append_state(state);
  output_layer_.append_state(state);
}

template <typename T>
void PoseHead<T>::init_default(HostRandom& random) {
  if (hidden_layer_) hidden_layer_->init_default(random);
  output_layer_.init_default(random);
}

template <typename T>
void PoseHead<T>::set_output_standardization(const PoseArray& mean, const PoseArray& std) {
  for (size_t k = 0; k < kPoseSize; ++k)
    if (!(std[k] > 0) || !std::isfinite(std[k]) || !std::isfinite(mean[k]))
      fail("pose head: output standardisation of component {} needs a finite mean and a positive std, got {} and {}",
           k, mean[k], std[k]);
  output_mean_ = mean, output_std_ = std;
  standardized_ = mean != PoseArray{0, 0, 0, 0, 0, 0} || std != PoseArray{1, 1, 1, 1, 1, 1};
  if (!standardized_) return;
  output_shift_ = Tensor<T>(*context_, {kPoseSize});
  output_scale_ = Tensor<T>(*context_, {kPoseSize});
  output_shift_.upload(std::vector<T>(mean.begin(), mean.end()));
  output_scale_.upload(std::vector<T>(std.begin(), std.end()));
}

template <typename T>
void PoseHead<T>::apply_output_affine(Tensor<T>& x, bool add_shift) {
  const size_t pairs = x.numel() / kPoseSize;
  launch(*context_, context_->kernel("model", "pose_affine", precision_options<T>()), cl::NDRange(pairs * kPoseSize), as_int(pairs), x, output_scale_, output_shift_, int(add_shift));
}

template <typename T>
const Tensor<T>& PoseHead<T>::forward(const Tensor<T>& x, const Pass& pass) {
  output_layer_.forward(hidden_layer_ ? hidden_layer_->forward(x, pass) : x, pass);
  // In place on the last layer's output: it has no activation, so its backward does not read it.
  if (standardized_) apply_output_affine(output_layer_.output(), true);
  return output_layer_.output();
}

template <typename T>
void PoseHead<T>::backward(Tensor<T>& dpose, Tensor<T>* dx) {
  if (standardized_) apply_output_affine(dpose, false);
  if (!hidden_layer_) return output_layer_.backward(dpose, dx);
  const size_t rows = dpose.numel() / kPoseSize;
  if (dhidden_.numel() != rows * hidden_layer_->out_features())
    dhidden_ = Tensor<T>(*context_, {rows, hidden_layer_->out_features()});
  output_layer_.backward(dpose, &dhidden_);
  hidden_layer_->backward(dhidden_, dx);
}

template class PoseHead<float>;
template class PoseHead<double>;

}  // namespace magicvo
