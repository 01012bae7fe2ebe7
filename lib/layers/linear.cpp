#include "layers/linear.hpp"

#include <cmath>

#include "blas/gemm.hpp"
#include "core/error.hpp"
#include "layers/activation.hpp"

namespace magicvo {

template <typename T>
Linear<T>::Linear(Context& context, std::string name, size_t in_features, size_t out_features, bool leaky_relu)
    : name_(std::move(name)),
      in_(in_features),
      out_(out_features),
      leaky_relu_(leaky_relu),
      weight_(context, name_ + ".weight", {out_features, in_features}),
      bias_(context, name_ + ".bias", {out_features}) {
  if (in_ == 0 || out_ == 0) fail("linear layer '{}': sizes must be positive ({} -> {})", name_, in_, out_);
}

template <typename T>
void Linear<T>::init_default(HostRandom& random) {
  const double bound = 1.0 / std::sqrt(static_cast<double>(in_));
  weight_.init_uniform(random, bound);
  bias_.init_uniform(random, bound);
}

template <typename T>
size_t Linear<T>::rows_of(const Tensor<T>& x, const char* what) const {
  if (x.numel() % in_ != 0)
    fail("linear layer '{}': {} {} is not a multiple of {} features", name_, what, shape_string(x.shape()), in_);
  return x.numel() / in_;
}

template <typename T>
Shape Linear<T>::output_shape(const Shape& input) const {
  if (input.empty() || input.back() != in_)
    fail("linear layer '{}': input {} does not end in {} features", name_, shape_string(input), in_);
  Shape out = input;
  out.back() = out_;
  return out;
}

template <typename T>
const Tensor<T>& Linear<T>::forward(const Tensor<T>& x, const Pass&) {
  const Shape out = output_shape(x.shape());
  const size_t rows = rows_of(x, "input");
  if (y_.shape() != out) y_ = Tensor<T>(x.context(), out);
  x_ = x;
  gemm<T>(Transpose::kNo, Transpose::kYes, rows, out_, in_, T(1), x, in_, weight_.value, in_, T(0), y_, out_);
  bias_activation_forward<T>(y_, &bias_.value, out_, 1, leaky_relu_);
  return y_;
}

template <typename T>
void Linear<T>::backward(Tensor<T>& dy, Tensor<T>* dx) {
  if (x_.empty()) fail("linear layer '{}': backward called before forward", name_);
  const size_t rows = rows_of(x_, "input");
  if (dy.numel() != rows * out_) fail("linear layer '{}': output gradient {} is not {}×{}", name_, shape_string(dy.shape()), rows, out_);
  if (dx && dx->numel() != x_.numel()) fail("linear layer '{}': input gradient differs from the input in size", name_);
  if (leaky_relu_) leaky_relu_backward<T>(dy, y_, dy);
  bias_grad_accumulate<T>(dy, rows, out_, 1, bias_.grad);
  // dW (out × in) += dz^T (out × N) · x (N × in); dx (N × in) = dz (N × out) · W (out × in)
  gemm<T>(Transpose::kYes, Transpose::kNo, out_, in_, rows, T(1), dy, out_, x_, in_, T(1), weight_.grad, in_);
  if (dx) gemm<T>(Transpose::kNo, Transpose::kNo, rows, in_, out_, T(1), dy, out_, weight_.value, in_, T(0), *dx, in_);
}

template class Linear<float>;
template class Linear<double>;

}  // namespace magicvo
