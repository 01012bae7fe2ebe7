#include "runtime/elementwise.hpp"

#include "runtime/launch.hpp"

namespace magicvo {

namespace {
template <typename T>
void check_same_count(const char* op, const Tensor<T>& x, const Tensor<T>& y) {
  if (x.numel() != y.numel())
    fail("{}: tensors {} and {} have different element counts", op, shape_string(x.shape()), shape_string(y.shape()));
}
}  // namespace

template <typename T>
void scale(T factor, const Tensor<T>& x, Tensor<T>& y) {
  check_same_count("scale", x, y);
  if (y.numel() == 0) return;
  Context& context = y.context();
  launch(context, context.kernel("elementwise", "scale", precision_options<T>()), cl::NDRange(y.numel()), as_int(y.numel()), factor, x, y);
}

template void scale<float>(float, const Tensor<float>&, Tensor<float>&);
template void scale<double>(double, const Tensor<double>&, Tensor<double>&);

}  // namespace magicvo
