#include "model/pose_head.hpp"

#include "core/error.hpp"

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
  return pose_;
}

template <typename T>
void PoseHead<T>::backward(Tensor<T>& dpose, Tensor<T>* dx) {
  if (input_.empty()) fail("pose head: backward called before forward");
  second_.backward(hidden_, pose_, dpose, &dhidden_);
  first_.backward(input_, hidden_, dhidden_, dx);
}

template class PoseHead<float>;
template class PoseHead<double>;

}  // namespace magicvo
