#include "layers/dropout.hpp"

#include "runtime/launch.hpp"

namespace magicvo {

template <typename T>
Dropout<T>::Dropout(double probability) : probability_(probability) {
  if (!(probability >= 0.0 && probability < 1.0)) fail("dropout probability must be in [0, 1), got {}", probability);
}

template <typename T>
void Dropout<T>::apply(const Tensor<T>& x, Tensor<T>& y, double probability, uint64_t seed, uint64_t offset,
                       uint64_t first) {
  if (x.numel() != y.numel())
    fail("dropout: input {} and output {} differ in size", shape_string(x.shape()), shape_string(y.shape()));
  if (x.numel() == 0) return;
  Context& context = y.context();
  launch(context, context.kernel("dropout", "dropout_apply", precision_options<T>()), cl::NDRange(x.numel()), as_int(x.numel()), x, y, static_cast<T>(probability), static_cast<cl_ulong>(seed),
         static_cast<cl_ulong>(offset), static_cast<cl_ulong>(first));
}

template <typename T>
const Tensor<T>& Dropout<T>::forward(const Tensor<T>& x, const Pass& pass) {
  active_ = pass.training && probability_ > 0;
  x_ = x;
  if (!active_) return x_;
  RandomStream& stream = pass.random("dropout");
  if (y_.shape() != x.shape()) y_ = Tensor<T>(x.context(), x.shape());
  seed_ = stream.seed;
  const uint64_t windows = x.shape().at(0), per_window = x.numel() / windows;
  const uint64_t total = pass.place.total ? pass.place.total : windows;
  if (pass.place.first + windows > total)
    fail("dropout: windows {}..{} of a batch of {}", pass.place.first, pass.place.first + windows - 1, total);
  offset_ = stream.reserve(total * per_window);
  first_ = pass.place.first * per_window;
  apply(x, y_, probability_, seed_, offset_, first_);
  return y_;
}

template <typename T>
void Dropout<T>::backward(Tensor<T>& dy, Tensor<T>* dx) {
  if (!dx) return;
  if (!active_) {
    if (dx->buffer().get() != dy.buffer().get() || dx->offset() != dy.offset()) dx->copy_from(dy);
    return;
  }
  apply(dy, *dx, probability_, seed_, offset_, first_);
}

template class Dropout<float>;
template class Dropout<double>;

}  // namespace magicvo
