#include "layers/conv2d.hpp"

#include <cmath>

#include "blas/gemm.hpp"
#include "core/error.hpp"
#include "layers/activation.hpp"
#include "runtime/launch.hpp"

namespace magicvo {

size_t Conv2dShape::output_extent(size_t input) const {
  if (input + 2 * padding < kernel) fail("convolution {}: input extent {} is smaller than the kernel", to_string(), input);
  return (input + 2 * padding - kernel) / stride + 1;
}

std::string Conv2dShape::to_string() const {
  return fmt::format("{}->{} k{} s{} p{}", in_channels, out_channels, kernel, stride, padding);
}

template <typename T>
Conv2d<T>::Conv2d(Context& context, std::string name, Conv2dShape shape, bool leaky_relu)
    : context_(&context),
      name_(std::move(name)),
      shape_(shape),
      leaky_relu_(leaky_relu),
      weight_(context, name_ + ".weight", {shape.out_channels, shape.in_channels, shape.kernel, shape.kernel}),
      bias_(context, name_ + ".bias", {shape.out_channels}) {
  if (shape.in_channels == 0 || shape.out_channels == 0 || shape.kernel == 0 || shape.stride == 0)
    fail("convolution '{}': invalid shape {}", name_, shape.to_string());
}

template <typename T>
void Conv2d<T>::init_default(HostRandom& random) {
  const double bound = 1.0 / std::sqrt(static_cast<double>(shape_.col_rows()));
  weight_.init_uniform(random, bound);
  bias_.init_uniform(random, bound);
}

template <typename T>
void Conv2d<T>::init_kaiming(HostRandom& random, double a) {
  weight_.init_normal(random, std::sqrt(2.0 / ((1.0 + a * a) * double(shape_.col_rows()))));
  bias_.value.fill(T(0));
}

template <typename T>
Shape Conv2d<T>::output_shape(const Shape& input) const {
  if (input.size() != 4 || input[1] != shape_.in_channels)
    fail("convolution '{}' ({}) expects input (N, {}, H, W), got {}", name_, shape_.to_string(), shape_.in_channels,
         shape_string(input));
  return {input[0], shape_.out_channels, shape_.output_extent(input[2]), shape_.output_extent(input[3])};
}

template <typename T>
size_t Conv2d<T>::workspace_elements(size_t height, size_t width) const {
  return shape_.col_rows() * shape_.output_extent(height) * shape_.output_extent(width);
}

template <typename T>
std::string Conv2d<T>::geometry_options() const {
  return fmt::format("{} -DKSIZE={} -DSTRIDE={} -DPAD={}", precision_options<T>(), shape_.kernel, shape_.stride,
                     shape_.padding);
}

template <typename T>
void Conv2d<T>::im2col(const Tensor<T>& image, size_t height, size_t width, const Shape& out, Tensor<T>& col) {
  launch(*context_, context_->kernel("conv", "im2col", geometry_options()), cl::NDRange(out[2] * out[3], shape_.col_rows()),
         cl::NullRange, as_int(shape_.in_channels), as_int(height), as_int(width), as_int(out[2]), as_int(out[3]), image,
         col);
}

namespace {
template <typename T>
void expect_shape(const std::string& layer, const char* what, const Tensor<T>& tensor, const Shape& expected) {
  if (tensor.shape() != expected)
    fail("convolution '{}': {} has shape {}, expected {}", layer, what, shape_string(tensor.shape()),
         shape_string(expected));
}
}  // namespace

template <typename T>
void Conv2d<T>::forward(const Tensor<T>& x, Tensor<T>& y, Tensor<T>& workspace) {
  const Shape out = output_shape(x.shape());
  expect_shape(name_, "output", y, out);
  const size_t batch = out[0], height = x.dim(2), width = x.dim(3), out_area = out[2] * out[3];
  const size_t rows = shape_.col_rows(), image = shape_.in_channels * height * width;
  if (workspace.numel() < rows * out_area)
    fail("convolution '{}': workspace has {} elements, needs {}", name_, workspace.numel(), rows * out_area);
  Tensor<T> col = workspace.view(0, {rows, out_area});
  for (size_t n = 0; n < batch; ++n) {
    im2col(x.view(n * image, {image}), height, width, out, col);
    Tensor<T> y_n = y.view(n * shape_.out_channels * out_area, {shape_.out_channels, out_area});
    gemm<T>(Transpose::kNo, Transpose::kNo, shape_.out_channels, out_area, rows, T(1), weight_.value, rows, col,
            out_area, T(0), y_n, out_area);
  }
  bias_activation_forward<T>(y, &bias_.value, shape_.out_channels, out_area, leaky_relu_);
}

template <typename T>
void Conv2d<T>::backward(const Tensor<T>& x, const Tensor<T>& y, Tensor<T>& dy, Tensor<T>* dx, Tensor<T>& workspace) {
  const Shape out = output_shape(x.shape());
  expect_shape(name_, "output", y, out);
  expect_shape(name_, "output gradient", dy, out);
  if (dx) expect_shape(name_, "input gradient", *dx, x.shape());
  const size_t batch = out[0], height = x.dim(2), width = x.dim(3), out_area = out[2] * out[3];
  const size_t rows = shape_.col_rows(), image = shape_.in_channels * height * width;
  const size_t out_image = shape_.out_channels * out_area;
  if (workspace.numel() < rows * out_area)
    fail("convolution '{}': workspace has {} elements, needs {}", name_, workspace.numel(), rows * out_area);

  if (leaky_relu_) leaky_relu_backward<T>(dy, y, dy);  // dy now holds dz, the pre-activation gradient
  bias_grad_accumulate<T>(dy, batch, shape_.out_channels, out_area, bias_.grad);

  Tensor<T> col = workspace.view(0, {rows, out_area});
  cl::Kernel& col2im = context_->kernel("conv", "col2im", geometry_options());
  for (size_t n = 0; n < batch; ++n) {
    const Tensor<T> dz_n = dy.view(n * out_image, {shape_.out_channels, out_area});
    // dW += dz_n (O × OHW) · col_n^T (OHW × CKK); images are added in order 0, 1, ...
    im2col(x.view(n * image, {image}), height, width, out, col);
    gemm<T>(Transpose::kNo, Transpose::kYes, shape_.out_channels, rows, out_area, T(1), dz_n, out_area, col, out_area,
            T(1), weight_.grad, rows);
    if (!dx) continue;
    // dcol = W^T (CKK × O) · dz_n (O × OHW), then gathered back onto the image.
    gemm<T>(Transpose::kYes, Transpose::kNo, rows, out_area, shape_.out_channels, T(1), weight_.value, rows, dz_n,
            out_area, T(0), col, out_area);
    Tensor<T> dx_n = dx->view(n * image, {image});
    launch(*context_, col2im, cl::NDRange(width, height, shape_.in_channels), cl::NullRange,
           as_int(shape_.in_channels), as_int(height), as_int(width), as_int(out[2]), as_int(out[3]), col, dx_n);
  }
}

template class Conv2d<float>;
template class Conv2d<double>;

}  // namespace magicvo
