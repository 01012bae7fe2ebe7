#include "layers/activation.hpp"

#include "runtime/launch.hpp"

namespace magicvo {

namespace {
constexpr size_t kBiasGradGroup = 64;  // BIAS_GRAD_GROUP of kernels/activation.cl, where the device allows it

template <typename T>
std::string activation_options(const Context& context) {
  return precision_options<T>() + " -DBIAS_GRAD_GROUP=" + std::to_string(context.reduction_group(kBiasGradGroup)) +
         context.item_walk_option();
}
}  // namespace

template <typename T>
void bias_activation_forward(Tensor<T>& y, const Tensor<T>* bias, size_t channels, size_t inner, bool leaky_relu,
                             T slope) {
  if (y.numel() == 0) return;
  if (y.numel() % (channels * inner) != 0)
    fail("bias_activation_forward: tensor {} is not a multiple of {} channels × {} positions", shape_string(y.shape()),
         channels, inner);
  if (bias && bias->numel() != channels)
    fail("bias_activation_forward: bias has {} elements for {} channels", bias->numel(), channels);
  Context& context = y.context();
  const Tensor<T>& bias_arg = bias ? *bias : y;  // any valid buffer when there is no bias
  launch(context, context.kernel("activation", "bias_activation_forward", activation_options<T>(context)),
         cl::NDRange(items_of_16(inner), y.numel() / inner), as_int(y.numel() / inner), as_int(channels), as_int(inner), y, bias_arg,
         bias ? 1 : 0, leaky_relu ? 1 : 0, slope);
}

template <typename T>
void leaky_relu_backward(const Tensor<T>& dy, const Tensor<T>& y, Tensor<T>& dz, T slope) {
  if (dy.numel() != y.numel() || dz.numel() != y.numel())
    fail("leaky_relu_backward: dy {}, y {} and dz {} differ in size", shape_string(dy.shape()), shape_string(y.shape()),
         shape_string(dz.shape()));
  if (y.numel() == 0) return;
  Context& context = y.context();
  launch(context, context.kernel("activation", "leaky_relu_backward", activation_options<T>(context)), cl::NDRange(y.numel()), as_int(y.numel()), dy, y, dz, slope);
}

template <typename T>
void bias_grad_accumulate(const Tensor<T>& dz, size_t batch, size_t channels, size_t inner, Tensor<T>& db) {
  if (dz.numel() != batch * channels * inner)
    fail("bias_grad: gradient {} is not {}×{}×{}", shape_string(dz.shape()), batch, channels, inner);
  if (db.numel() != channels) fail("bias_grad: bias gradient has {} elements for {} channels", db.numel(), channels);
  if (channels == 0) return;
  Context& context = dz.context();
  launch_in_groups(context, context.kernel("activation", "bias_grad", activation_options<T>(context)),
         cl::NDRange(channels * context.reduction_group(kBiasGradGroup)), cl::NDRange(context.reduction_group(kBiasGradGroup)),
         as_int(batch), as_int(channels),
         as_int(inner), dz, db);
}

#define MAGICVO_INSTANTIATE(T)                                                                               \
  template void bias_activation_forward<T>(Tensor<T>&, const Tensor<T>*, size_t, size_t, bool, T);          \
  template void leaky_relu_backward<T>(const Tensor<T>&, const Tensor<T>&, Tensor<T>&, T);                  \
  template void bias_grad_accumulate<T>(const Tensor<T>&, size_t, size_t, size_t, Tensor<T>&);
MAGICVO_INSTANTIATE(float)
MAGICVO_INSTANTIATE(double)
#undef MAGICVO_INSTANTIATE

}  // namespace magicvo
