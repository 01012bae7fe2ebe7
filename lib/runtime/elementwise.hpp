#pragma once
// Element-wise operations on device tensors (kernels/elementwise.cl).
#include "runtime/tensor.hpp"

namespace magicvo {

// y = alpha * x + beta * y; x and y have the same element count.
template <typename T>
void axpby(T alpha, const Tensor<T>& x, T beta, Tensor<T>& y);

// y = factor * x (y may be x).
template <typename T>
void scale(T factor, const Tensor<T>& x, Tensor<T>& y);

}  // namespace magicvo
