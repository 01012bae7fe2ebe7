#include "layers/batch_norm.hpp"

#include "layers/activation.hpp"
#include "runtime/launch.hpp"

namespace magicvo {

namespace {
constexpr size_t kBatchNormGroup = 64;  // BN_GROUP of kernels/batch_norm.cl, where the device allows it
}  // namespace

template <typename T>
BatchNorm<T>::BatchNorm(Context& context, std::string name, size_t channels, bool leaky_relu, double eps,
                        double momentum)
    : context_(&context),
      name_(std::move(name)),
      channels_(channels),
      leaky_relu_(leaky_relu),
      eps_(eps),
      momentum_(momentum),
      weight_(context, name_ + ".weight", {channels}),
      bias_(context, name_ + ".bias", {channels}),
      running_mean_(context, {channels}),
      running_var_(context, {channels}),
      batch_mean_(context, {channels}),
      batch_var_(context, {channels}),
      sums_(context, {2 * channels}) {
  if (channels == 0) fail("batch norm '{}': no channels", name_);
  if (!(eps > 0) || !(momentum >= 0 && momentum <= 1))
    fail("batch norm '{}': eps must be positive and momentum in [0, 1], got {} and {}", name_, eps, momentum);
  HostRandom unused(0);
  init_default(unused);
}

template <typename T>
void BatchNorm<T>::init_default(HostRandom&) {
  weight_.value.fill(T(1));
  bias_.value.fill(T(0));
  running_mean_.fill(T(0));
  running_var_.fill(T(1));
}

template <typename T>
void BatchNorm<T>::append_state(std::vector<StateTensor<T>>& state) {
  append_parameter(state, weight_);
  append_parameter(state, bias_);
  state.push_back({name_ + ".running_mean", &running_mean_, nullptr});
  state.push_back({name_ + ".running_var", &running_var_, nullptr});
}

template <typename T>
size_t BatchNorm<T>::inner_of(const Shape& shape) const {
  if (shape.size() < 2 || shape[1] != channels_ || shape[0] == 0)
    fail("batch norm '{}': input must be (N >= 1, {}, ...), got {}", name_, channels_, shape_string(shape));
  size_t inner = 1;
  for (size_t i = 2; i < shape.size(); ++i) inner *= shape[i];
  return inner;
}

template <typename T>
Shape BatchNorm<T>::output_shape(const Shape& input) const {
  inner_of(input);
  return input;
}

template <typename T>
std::string BatchNorm<T>::options() const {
  return precision_options<T>() + " -DBN_GROUP=" + std::to_string(context_->reduction_group(kBatchNormGroup)) +
         context_->item_walk_option();
}

template <typename T>
const Tensor<T>& BatchNorm<T>::forward(const Tensor<T>& x, const Pass& pass) {
  const size_t inner = inner_of(x.shape()), batch = x.dim(0);
  if (pass.training && batch * inner < 2)
    fail("batch norm '{}': training needs more than one value per channel, got input {}", name_, shape_string(x.shape()));
  if (y_.shape() != x.shape()) y_ = Tensor<T>(*context_, x.shape());
  x_ = x;
  trained_pass_ = pass.training;
  if (pass.training) {
    const size_t group = context_->reduction_group(kBatchNormGroup);
    launch_in_groups(*context_, context_->kernel("batch_norm", "batch_norm_statistics", options()),
                     cl::NDRange(channels_ * group), cl::NDRange(group), as_int(batch), as_int(channels_),
                     as_int(inner), x, batch_mean_, batch_var_, running_mean_, running_var_, T(momentum_));
  }
  const Tensor<T>& mean = pass.training ? batch_mean_ : running_mean_;
  const Tensor<T>& var = pass.training ? batch_var_ : running_var_;
  launch(*context_, context_->kernel("batch_norm", "batch_norm_forward", options()),
         cl::NDRange(inner, batch * channels_), as_int(batch * channels_), as_int(channels_), as_int(inner), x, mean,
         var, weight_.value, bias_.value, T(eps_), leaky_relu_ ? 1 : 0, T(kLeakyReluSlope), y_);
  return y_;
}

template <typename T>
void BatchNorm<T>::backward(Tensor<T>& dy, Tensor<T>* dx) {
  if (x_.empty()) fail("batch norm '{}': backward called before forward", name_);
  if (dy.shape() != x_.shape())
    fail("batch norm '{}': output gradient {} for output {}", name_, shape_string(dy.shape()), shape_string(x_.shape()));
  if (dx && dx->numel() != x_.numel()) fail("batch norm '{}': input gradient differs from the input in size", name_);
  const size_t inner = inner_of(x_.shape()), batch = x_.dim(0);
  if (leaky_relu_) leaky_relu_backward<T>(dy, y_, dy);  // dy now holds the gradient before the activation
  const Tensor<T>& mean = trained_pass_ ? batch_mean_ : running_mean_;
  const Tensor<T>& var = trained_pass_ ? batch_var_ : running_var_;
  const size_t group = context_->reduction_group(kBatchNormGroup);
  launch_in_groups(*context_, context_->kernel("batch_norm", "batch_norm_backward_reduce", options()),
                   cl::NDRange(channels_ * group), cl::NDRange(group), as_int(batch), as_int(channels_), as_int(inner),
                   dy, x_, mean, var, T(eps_), sums_, weight_.grad, bias_.grad);
  if (!dx) return;
  launch(*context_, context_->kernel("batch_norm", "batch_norm_backward_input", options()),
         cl::NDRange(inner, batch * channels_), as_int(batch * channels_), as_int(channels_), as_int(inner), dy, x_,
         mean, var, weight_.value, sums_, T(eps_), trained_pass_ ? 1 : 0, *dx);
}

template class BatchNorm<float>;
template class BatchNorm<double>;

}  // namespace magicvo
