#include "reference_layers.hpp"

#include <cmath>

namespace magicvo::reference {

double leaky_relu(double value, double slope) { return value < 0 ? value * slope : value; }

Array4 conv2d_forward(const Array4& x, const std::vector<double>& weight, const std::vector<double>& bias,
                      const Conv2dShape& s, bool use_activation, double slope) {
  const size_t k = s.kernel;
  Array4 y(x.n, s.out_channels, s.output_extent(x.h), s.output_extent(x.w));
  for (size_t n = 0; n < x.n; ++n)
    for (size_t o = 0; o < s.out_channels; ++o)
      for (size_t oy = 0; oy < y.h; ++oy)
        for (size_t ox = 0; ox < y.w; ++ox) {
          double sum = bias[o];
          for (size_t c = 0; c < s.in_channels; ++c)
            for (size_t ky = 0; ky < k; ++ky)
              for (size_t kx = 0; kx < k; ++kx) {
                const long iy = long(oy * s.stride + ky) - long(s.padding);
                const long ix = long(ox * s.stride + kx) - long(s.padding);
                if (iy < 0 || ix < 0 || iy >= long(x.h) || ix >= long(x.w)) continue;
                sum += weight[((o * s.in_channels + c) * k + ky) * k + kx] * x.at(n, c, iy, ix);
              }
          y.at(n, o, oy, ox) = use_activation ? leaky_relu(sum, slope) : sum;
        }
  return y;
}

Conv2dGradients conv2d_backward(const Array4& x, const std::vector<double>& weight, const Array4& y, const Array4& dy,
                                const Conv2dShape& s, bool use_activation, double slope) {
  const size_t k = s.kernel;
  Conv2dGradients g{Array4(x.n, x.c, x.h, x.w), std::vector<double>(weight.size(), 0.0),
                    std::vector<double>(s.out_channels, 0.0)};
  for (size_t n = 0; n < x.n; ++n)
    for (size_t o = 0; o < s.out_channels; ++o)
      for (size_t oy = 0; oy < y.h; ++oy)
        for (size_t ox = 0; ox < y.w; ++ox) {
          double dz = dy.at(n, o, oy, ox);
          if (use_activation && y.at(n, o, oy, ox) <= 0) dz *= slope;
          g.dbias[o] += dz;
          for (size_t c = 0; c < s.in_channels; ++c)
            for (size_t ky = 0; ky < k; ++ky)
              for (size_t kx = 0; kx < k; ++kx) {
                const long iy = long(oy * s.stride + ky) - long(s.padding);
                const long ix = long(ox * s.stride + kx) - long(s.padding);
                if (iy < 0 || ix < 0 || iy >= long(x.h) || ix >= long(x.w)) continue;
                const size_t wi = ((o * s.in_channels + c) * k + ky) * k + kx;
                g.dweight[wi] += dz * x.at(n, c, iy, ix);
                g.dx.at(n, c, iy, ix) += dz * weight[wi];
              }
        }
  return g;
}

}  // namespace magicvo::reference

namespace magicvo::reference {

namespace {
double sigmoid(double x) { return 1.0 / (1.0 + std::exp(-x)); }
}  // namespace

std::vector<double> lstm_forward(const std::vector<double>& x, size_t batch, size_t steps, size_t input_size,
                                 size_t hidden, bool bidirectional,
                                 const std::vector<std::vector<LstmDirectionWeights>>& weights, double dropout,
                                 RandomStream* stream) {
  const size_t directions = bidirectional ? 2 : 1, width = directions * hidden;
  std::vector<double> input = x;
  size_t in = input_size;
  std::vector<double> output;
  for (size_t l = 0; l < weights.size(); ++l) {
    output.assign(batch * steps * width, 0.0);
    for (size_t d = 0; d < directions; ++d) {
      const LstmDirectionWeights& w = weights[l][d];
      for (size_t b = 0; b < batch; ++b) {
        std::vector<double> h(hidden, 0.0), c(hidden, 0.0), pre(4 * hidden);
        for (size_t s = 0; s < steps; ++s) {
          const size_t t = d == 1 ? steps - 1 - s : s;
          const double* xt = &input[(b * steps + t) * in];
          for (size_t r = 0; r < 4 * hidden; ++r) {
            double sum = w.bias_ih[r] + w.bias_hh[r];
            for (size_t k = 0; k < in; ++k) sum += w.weight_ih[r * in + k] * xt[k];
            for (size_t k = 0; k < hidden; ++k) sum += w.weight_hh[r * hidden + k] * h[k];
            pre[r] = sum;
          }
          for (size_t j = 0; j < hidden; ++j) {  // gate order i, f, g, o
            const double i = sigmoid(pre[j]), f = sigmoid(pre[hidden + j]);
            const double g = std::tanh(pre[2 * hidden + j]), o = sigmoid(pre[3 * hidden + j]);
            c[j] = f * c[j] + i * g;
            h[j] = o * std::tanh(c[j]);
            output[(b * steps + t) * width + d * hidden + j] = h[j];
          }
        }
      }
    }
    if (l + 1 < weights.size() && dropout > 0 && stream) {
      const uint64_t offset = stream->reserve(output.size());
      for (size_t i = 0; i < output.size(); ++i)
        output[i] = philox_uniform(stream->seed, offset, i) >= float(dropout) ? output[i] / (1.0 - dropout) : 0.0;
    }
    input = output;
    in = width;
  }
  return output;
}

}  // namespace magicvo::reference

namespace magicvo::reference {

std::vector<double> batch_norm_forward(const std::vector<double>& x, size_t batch, size_t channels, size_t inner,
                                       const std::vector<double>& gamma, const std::vector<double>& beta, double eps,
                                       bool training, const std::vector<double>& running_mean,
                                       const std::vector<double>& running_var, double slope,
                                       std::vector<double>* batch_mean, std::vector<double>* batch_var) {
  std::vector<double> y(x.size()), means(channels), vars(channels);
  const double count = double(batch * inner);
  for (size_t c = 0; c < channels; ++c) {
    double mean = running_mean[c], var = running_var[c];
    if (training) {
      double sum = 0, squares = 0;
      for (size_t n = 0; n < batch; ++n)
        for (size_t p = 0; p < inner; ++p) sum += x[(n * channels + c) * inner + p];
      mean = sum / count;
      for (size_t n = 0; n < batch; ++n)
        for (size_t p = 0; p < inner; ++p) squares += std::pow(x[(n * channels + c) * inner + p] - mean, 2);
      var = squares / count;
    }
    means[c] = mean, vars[c] = var;
    for (size_t n = 0; n < batch; ++n)
      for (size_t p = 0; p < inner; ++p) {
        const size_t i = (n * channels + c) * inner + p;
        const double value = gamma[c] * (x[i] - mean) / std::sqrt(var + eps) + beta[c];
        y[i] = slope > 0 ? leaky_relu(value, slope) : value;
      }
  }
  if (batch_mean) *batch_mean = means;
  if (batch_var) *batch_var = vars;
  return y;
}

}  // namespace magicvo::reference
