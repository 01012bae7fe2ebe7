#include "reference/reference_layers.hpp"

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
