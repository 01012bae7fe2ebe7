#include "model/pose_head.hpp"

#include <cmath>

#include "core/error.hpp"
#include "runtime/launch.hpp"

namespace magicvo {

template <typename T>
PoseHead<T>::PoseHead(Context& context, std::string prefix, size_t in_features, size_t hidden)
    : context_(&context),
      first_(context, prefix + ".0", in_features, hidden, /*leaky_relu=*/true),
      second_(context, prefix + ".2", hidden, kPoseSize, /*leaky_relu=*/false) {}

template <typename T>
ParameterList<T> PoseHead<T>::parameters() {
  return {&first_.weight(), &first_.bias(), &second_.weight(), &second_.bias()};
}

template <typename T>
void PoseHead<T>::init_default(HostRandom& random) {
  first_.init_default(random);
  second_.init_default(random);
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
const Tensor<T>& PoseHead<T>::forward(const Tensor<T>& x) {
  if (x.numel() % first_.in_features() != 0)
    fail("pose head: input {} is not a multiple of {} features", shape_string(x.shape()), first_.in_features());
  const size_t rows = x.numel() / first_.in_features();
  if (hidden_.empty() || hidden_.dim(0) != rows) {
    hidden_ = Tensor<T>(*context_, {rows, first_.out_features()});
    dhidden_ = Tensor<T>(*context_, {rows, first_.out_features()});
    pose_ = Tensor<T>(*context_, {rows, kPoseSize});
  }
  input_ = x;
  first_.forward(x, hidden_);
  second_.forward(hidden_, pose_);
  if (standardized_) apply_output_affine(pose_, true);
  return pose_;
}

template <typename T>
void PoseHead<T>::backward(Tensor<T>& dpose, Tensor<T>* dx) {
  if (input_.empty()) fail("pose head: backward called before forward");
  // fc.2 has no activation, so its backward does not read pose_ (which holds the affine's output).
  if (standardized_) apply_output_affine(dpose, false);
  second_.backward(hidden_, pose_, dpose, &dhidden_);
  first_.backward(input_, hidden_, dhidden_, dx);
}

template class PoseHead<float>;
template class PoseHead<double>;

}  // namespace magicvo
