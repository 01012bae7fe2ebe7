#include "layers/dropout.hpp"

#include "runtime/launch.hpp"

namespace magicvo {

template <typename T>
Dropout<T>::Dropout(double probability) : probability_(probability) {
  if (!(probability >= 0.0 && probability < 1.0)) fail("dropout probability must be in [0, 1), got {}", probability);
}

template <typename T>
void Dropout<T>::apply(const Tensor<T>& x, Tensor<T>& y, double probability, uint64_t seed, uint64_t offset) {
  if (x.numel() != y.numel())
    fail("dropout: input {} and output {} differ in size", shape_string(x.shape()), shape_string(y.shape()));
  if (x.numel() == 0) return;
  Context& context = y.context();
  launch(context, context.kernel("dropout", "dropout_apply", precision_options<T>()), cl::NDRange(x.numel()), as_int(x.numel()), x, y, static_cast<T>(probability), static_cast<cl_ulong>(seed),
         static_cast<cl_ulong>(offset));
}

template <typename T>
void Dropout<T>::forward(const Tensor<T>& x, Tensor<T>& y, RandomStream& stream, bool training) {
  active_ = training && probability_ > 0;
  if (!active_) {
    if (&x != &y) y.copy_from(x);
    return;
  }
  seed_ = stream.seed;
  offset_ = stream.reserve(x.numel());
  apply(x, y, probability_, seed_, offset_);
}

template <typename T>
void Dropout<T>::backward(const Tensor<T>& dy, Tensor<T>& dx) const {
  if (!active_) {
    if (&dy != &dx) dx.copy_from(dy);
    return;
  }
  apply(dy, dx, probability_, seed_, offset_);
}

template class Dropout<float>;
template class Dropout<double>;

}  // namespace magicvo
