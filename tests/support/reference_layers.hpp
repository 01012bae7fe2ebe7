#pragma once
// Host reference implementations in double precision, written directly from the definitions
// (no im2col, no GEMM), used by the tests to check the device kernels.
#include <vector>

#include "core/philox.hpp"
#include "layers/conv2d.hpp"

namespace magicvo::reference {

// A row-major NCHW array.
struct Array4 {
  size_t n = 0, c = 0, h = 0, w = 0;
  std::vector<double> data;
  Array4() = default;
  Array4(size_t n_, size_t c_, size_t h_, size_t w_) : n(n_), c(c_), h(h_), w(w_), data(n_ * c_ * h_ * w_, 0.0) {}
  double& at(size_t i, size_t j, size_t y, size_t x) { return data[((i * c + j) * h + y) * w + x]; }
  double at(size_t i, size_t j, size_t y, size_t x) const { return data[((i * c + j) * h + y) * w + x]; }
};

double leaky_relu(double value, double slope);

// y = act(conv(x, weight) + bias), weight (O, I, K, K) row-major.
Array4 conv2d_forward(const Array4& x, const std::vector<double>& weight, const std::vector<double>& bias,
                      const Conv2dShape& shape, bool leaky_relu, double slope);

struct Conv2dGradients {
  Array4 dx;
  std::vector<double> dweight, dbias;
};
// Gradients for output gradient dy, given the forward pass's output y (for the activation).
Conv2dGradients conv2d_backward(const Array4& x, const std::vector<double>& weight, const Array4& y, const Array4& dy,
                                const Conv2dShape& shape, bool leaky_relu, double slope);

}  // namespace magicvo::reference

namespace magicvo::reference {

// One LSTM direction's parameters, PyTorch layout, as doubles.
struct LstmDirectionWeights {
  std::vector<double> weight_ih, weight_hh, bias_ih, bias_hh;  // (4H, I), (4H, H), (4H), (4H)
};

// nn.LSTM(batch_first=True) forward from the definition: x (B, T, I) row-major -> (B, T, D·H).
// weights[l][d]. With dropout > 0 the outputs of every layer but the last are dropped with the
// masks the device draws from `stream` (lib/core/philox.hpp), in the same order.
std::vector<double> lstm_forward(const std::vector<double>& x, size_t batch, size_t steps, size_t input_size,
                                 size_t hidden, bool bidirectional,
                                 const std::vector<std::vector<LstmDirectionWeights>>& weights, double dropout,
                                 RandomStream* stream);

}  // namespace magicvo::reference

namespace magicvo::reference {

// nn.BatchNorm2d's forward from the definition on x (N, C, inner) row-major, then LeakyReLU when
// `slope` > 0: the batch's mean and biased variance in training (written to batch_mean, batch_var
// when given), `running_mean` and `running_var` in evaluation.
std::vector<double> batch_norm_forward(const std::vector<double>& x, size_t batch, size_t channels, size_t inner,
                                       const std::vector<double>& gamma, const std::vector<double>& beta, double eps,
                                       bool training, const std::vector<double>& running_mean,
                                       const std::vector<double>& running_var, double slope,
                                       std::vector<double>* batch_mean = nullptr,
                                       std::vector<double>* batch_var = nullptr);

}  // namespace magicvo::reference
