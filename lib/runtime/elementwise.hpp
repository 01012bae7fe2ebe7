#pragma once
// Element-wise operations on device tensors (kernels/elementwise.cl).
#include "runtime/tensor.hpp"

namespace magicvo {

// y = factor * x (y may be x).
template <typename T>
void scale(T factor, const Tensor<T>& x, Tensor<T>& y);

}  // namespace magicvo
