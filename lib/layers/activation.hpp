#pragma once
// Bias addition and LeakyReLU, forward and backward (kernels/activation.cl), shared by the
// convolutions (inner = H*W) and fully connected layers (inner = 1). Tensors are (N, C, inner).
#include "runtime/tensor.hpp"

namespace magicvo {

inline constexpr double kLeakyReluSlope = 0.1;  // FlowNetS's and the paper's

// y = act(y + bias[c]) in place; `bias` may be null (no bias); act is LeakyReLU(slope) or identity.
template <typename T>
void bias_activation_forward(Tensor<T>& y, const Tensor<T>* bias, size_t channels, size_t inner, bool leaky_relu,
                             T slope = T(kLeakyReluSlope));

// dz = dy * LeakyReLU'(.), read off the layer's output y (slope > 0 keeps the sign). dz may be dy.
template <typename T>
void leaky_relu_backward(const Tensor<T>& dy, const Tensor<T>& y, Tensor<T>& dz, T slope = T(kLeakyReluSlope));

// db[c] += sum over n and inner of dz[n, c, :], in a fixed order.
template <typename T>
void bias_grad_accumulate(const Tensor<T>& dz, size_t batch, size_t channels, size_t inner, Tensor<T>& db);

}  // namespace magicvo
