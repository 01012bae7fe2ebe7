#include "layers/conv2d.hpp"

#include <algorithm>
#include <cmath>
#include <cstdlib>
#include <optional>
#include <string>

#include "blas/gemm.hpp"
#include "core/runtime_options.hpp"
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

namespace {
// $MAGICVO_CONV_ALGORITHM, read once (every forward and backward asks).
std::optional<ConvAlgorithm> conv_algorithm_from_environment() {
  static const std::optional<ConvAlgorithm> choice = []() -> std::optional<ConvAlgorithm> {
    const std::string& forced = runtime_options().conv_algorithm;
    if (forced.empty() || forced == "auto") return std::nullopt;
    if (const auto algorithm = enum_from_name<ConvAlgorithm>(forced)) return algorithm;
    fail("MAGICVO_CONV_ALGORITHM is '{}': {} or auto", forced, enum_choices<ConvAlgorithm>());
  }();
  return choice;
}
}  // namespace

ConvAlgorithm default_conv_algorithm(const Conv2dShape& shape, size_t out_area, size_t element_bytes) {
  constexpr size_t kDirectMaxChannels = 64, kDirectMaxGradientBytes = 256 << 10;
  if (const auto chosen = conv_algorithm_from_environment()) return *chosen;
  const bool direct = shape.out_channels <= kDirectMaxChannels && shape.stride > 1 &&
                      out_area * shape.out_channels * element_bytes <= kDirectMaxGradientBytes;
  return direct ? ConvAlgorithm::kDirect : ConvAlgorithm::kColumns;
}

template <typename T>
Conv2d<T>::Conv2d(Context& context, std::string name, Conv2dShape shape, bool leaky_relu, bool has_bias)
    : context_(&context),
      name_(std::move(name)),
      shape_(shape),
      leaky_relu_(leaky_relu),
      weight_(context, name_ + ".weight", {shape.out_channels, shape.in_channels, shape.kernel, shape.kernel}),
      bias_(has_bias ? Parameter<T>(context, name_ + ".bias", {shape.out_channels}) : Parameter<T>()) {
  if (shape.in_channels == 0 || shape.out_channels == 0 || shape.kernel == 0 || shape.stride == 0)
    fail("convolution '{}': invalid shape {}", name_, shape.to_string());
  set_workspace_limit(kDefaultWorkspaceLimit);
}

template <typename T>
void Conv2d<T>::init_default(HostRandom& random) {
  const double bound = 1.0 / std::sqrt(static_cast<double>(shape_.col_rows()));
  weight_.init_uniform(random, bound);
  if (has_bias()) bias_.init_uniform(random, bound);
}

template <typename T>
void Conv2d<T>::init_kaiming(HostRandom& random, double a) {
  weight_.init_normal(random, std::sqrt(2.0 / ((1.0 + a * a) * double(shape_.col_rows()))));
  if (has_bias()) bias_.value.fill(T(0));
}

template <typename T>
ConvAlgorithm Conv2d<T>::algorithm(size_t height, size_t width) const {
  if (forced_algorithm_) return *forced_algorithm_;
  return default_conv_algorithm(shape_, shape_.output_extent(height) * shape_.output_extent(width), sizeof(T));
}

template <typename T>
Shape Conv2d<T>::output_shape(const Shape& input) const {
  if (input.size() != 4 || input[1] != shape_.in_channels)
    fail("convolution '{}' ({}) expects input (N, {}, H, W), got {}", name_, shape_.to_string(), shape_.in_channels,
         shape_string(input));
  return {input[0], shape_.out_channels, shape_.output_extent(input[2]), shape_.output_extent(input[3])};
}

template <typename T>
size_t Conv2d<T>::workspace_per_image(size_t height, size_t width) const {
  const size_t out_area = shape_.output_extent(height) * shape_.output_extent(width);
  const size_t columns = (shape_.col_rows() + shape_.out_channels) * out_area;
  if (builds_columns(height, width)) return columns;
  // The weight gradient's channel-last dz, partial sums and padded x; the input gradient's weights
  // (once, within one image's share) and padded dz.
  const size_t channels = shape_.out_channels, rows = shape_.col_rows();
  const size_t padded_dz = channels * shape_.output_extent(height) * dz_padding(width).width;
  return std::max(channels * (out_area + rows) + padded_image_elements(height, width), rows * channels + padded_dz);
}

// The padded copy's width: the padding on both sides, and on the right whatever the direct
// kernel's last tile of kDirectTile outputs reads beyond it.
template <typename T>
size_t Conv2d<T>::padded_width(size_t width) const {
  return std::max(width + 2 * shape_.padding, (output_tiles(width) * kDirectTile - 1) * shape_.stride + shape_.kernel);
}

template <typename T>
size_t Conv2d<T>::output_tiles(size_t width) const {
  return (shape_.output_extent(width) + kDirectTile - 1) / kDirectTile;
}

template <typename T>
size_t Conv2d<T>::padded_image_elements(size_t height, size_t width) const {
  return shape_.in_channels * (height + 2 * shape_.padding) * padded_width(width);
}

template <typename T>
size_t Conv2d<T>::workspace_elements(size_t batch, size_t height, size_t width, size_t limit) const {
  const size_t per_image = workspace_per_image(height, width);
  return per_image * std::max<size_t>(1, std::min(batch, limit / per_image));
}

template <typename T>
size_t Conv2d<T>::images_per_chunk(const Tensor<T>& workspace, size_t height, size_t width) const {
  const size_t per_image = workspace_per_image(height, width);
  if (workspace.numel() < per_image)
    fail("convolution '{}': workspace has {} elements, one image needs {}", name_, workspace.numel(), per_image);
  return workspace.numel() / per_image;
}

template <typename T>
std::string Conv2d<T>::geometry_options() const {
  return fmt::format("{} -DKSIZE={} -DSTRIDE={} -DPAD={}", precision_options<T>(), shape_.kernel, shape_.stride,
                     shape_.padding);
}

template <typename T>
void Conv2d<T>::im2col(const Tensor<T>& images_in, size_t images, size_t height, size_t width, const Shape& out,
                       Tensor<T>& col) {
  launch(*context_, context_->kernel("conv", "im2col", geometry_options()),
         cl::NDRange(items_of_16(out[3]), out[2], shape_.col_rows() * images), as_int(shape_.in_channels),
         as_int(height), as_int(width), as_int(out[2]), as_int(out[3]), as_int(images), images_in, col);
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
size_t Conv2d<T>::col_elements(const Shape& x) const {
  const Shape out = output_shape(x);
  return shape_.col_rows() * out[0] * out[2] * out[3];
}

template <typename T>
size_t Conv2d<T>::product_elements(const Shape& x) const {
  const Shape out = output_shape(x);
  return shape_.out_channels * out[0] * out[2] * out[3];
}

// Images per GEMM: the whole batch when its column matrix is kept outside the workspace (which
// then holds only the channel-major product), else as many as the workspace holds.
template <typename T>
size_t Conv2d<T>::chunk_for(const Tensor<T>& workspace, const Tensor<T>* kept_col, const Shape& x) const {
  if (!kept_col) return images_per_chunk(workspace, x[2], x[3]);
  if (kept_col->numel() != col_elements(x))
    fail("convolution '{}': kept column matrix has {} elements, the batch needs {}", name_, kept_col->numel(),
         col_elements(x));
  if (workspace.numel() < product_elements(x))
    fail("convolution '{}': workspace has {} elements, the batch's product needs {}", name_, workspace.numel(),
         product_elements(x));
  return x[0];
}

namespace {
// The direct kernels' channel vector: the widest of 16, 8, 4, 2, 1 that divides the channels.
size_t direct_vector_width(size_t channels) {
  size_t width = 16;
  while (channels % width != 0) width /= 2;
  return width;
}
}  // namespace

template <typename T>
std::string Conv2d<T>::direct_options(size_t vector_channels) const {
  return geometry_options() + fmt::format(" -DVEC={} -DOUT_TILE={}", direct_vector_width(vector_channels), kDirectTile);
}

template <typename T>
void Conv2d<T>::pad_for_direct(const Tensor<T>& images, size_t m, size_t height, size_t width, Tensor<T>& padded) {
  const size_t pad = shape_.padding;
  launch(*context_, context_->kernel("conv", "pad_images", geometry_options()),
         cl::NDRange(items_of_16(padded_width(width)), height + 2 * pad, m * shape_.in_channels), as_int(m * shape_.in_channels),
         as_int(height), as_int(width), as_int(pad), as_int(pad), as_int(height + 2 * pad), as_int(padded_width(width)),
         images, padded);
}

// dz's padding for conv_direct_input_grad: an item of phase p reads dz columns q + d for its q in
// [q0, q0 + kDirectTile), d = (p + padding - kw) / stride over the kw that divide, so dz needs
// -min(d) zeros on the left and room for the last tile's q + max(d) on the right.
template <typename T>
typename Conv2d<T>::DzPadding Conv2d<T>::dz_padding(size_t width) const {
  const long stride = long(shape_.stride), pad = long(shape_.padding);
  long d_min = 0, d_max = 0;
  for (long phase = 0; phase < stride; ++phase)
    for (long kw = 0; kw < long(shape_.kernel); ++kw)
      if ((phase + pad - kw) % stride == 0) {
        d_min = std::min(d_min, (phase + pad - kw) / stride);
        d_max = std::max(d_max, (phase + pad - kw) / stride);
      }
  const size_t tiles = input_tiles(width), left = size_t(-d_min);
  return {left, left + std::max(shape_.output_extent(width), tiles * kDirectTile + size_t(d_max))};
}

template <typename T>
size_t Conv2d<T>::input_tiles(size_t width) const {
  const size_t per_phase = (width + shape_.stride - 1) / shape_.stride;
  return (per_phase + kDirectTile - 1) / kDirectTile;
}

template <typename T>
void Conv2d<T>::input_grad_direct(const Tensor<T>& dz, size_t m, size_t height, size_t width, const Shape& out,
                                  Tensor<T>& dx, Tensor<T>& workspace) {
  const size_t rows = shape_.col_rows(), channels = shape_.out_channels, kk = shape_.kernel * shape_.kernel;
  const DzPadding padding = dz_padding(width);
  Tensor<T> weight_x = workspace.view(0, {channels, kk, shape_.in_channels});  // (O, K, K, C)
  Tensor<T> padded = workspace.view(rows * channels, {m * channels * out[2] * padding.width});
  launch(*context_, context_->kernel("conv", "transpose_planes", geometry_options()),
         cl::NDRange(kk, shape_.in_channels, channels), as_int(channels), as_int(shape_.in_channels), as_int(kk),
         weight_.value, weight_x);
  launch(*context_, context_->kernel("conv", "pad_images", geometry_options()),
         cl::NDRange(items_of_16(padding.width), out[2], m * channels), as_int(m * channels), as_int(out[2]), as_int(out[3]), 0,
         as_int(padding.left), as_int(out[2]), as_int(padding.width), dz, padded);
  launch(*context_, context_->kernel("conv", "conv_direct_input_grad", direct_options(shape_.in_channels)),
         cl::NDRange(shape_.in_channels / direct_vector_width(shape_.in_channels), input_tiles(width),
                     m * height * shape_.stride),
         as_int(shape_.in_channels), as_int(height), as_int(width), as_int(channels), as_int(out[2]),
         as_int(padding.width), as_int(padding.left), as_int(m), padded, weight_x, dx);
}

template <typename T>
void Conv2d<T>::forward_direct(const Tensor<T>& x, Tensor<T>& y, Tensor<T>& workspace) {
  const Shape out = output_shape(x.shape());
  const size_t batch = out[0], height = x.dim(2), width = x.dim(3), out_area = out[2] * out[3];
  const size_t rows = shape_.col_rows(), channels = shape_.out_channels, image = shape_.in_channels * height * width;
  const size_t padded_image = padded_image_elements(height, width);
  const size_t chunk = images_per_chunk(workspace, height, width);
  Tensor<T> weight_t = workspace.view(0, {rows, channels});
  launch(*context_, context_->kernel("conv", "transpose_planes", geometry_options()), cl::NDRange(rows, channels, 1),
         1, as_int(channels), as_int(rows), weight_.value, weight_t);
  cl::Kernel& direct = context_->kernel("conv", "conv_direct_forward", direct_options(shape_.out_channels));
  for (size_t n0 = 0; n0 < batch; n0 += chunk) {
    const size_t m = std::min(chunk, batch - n0);
    Tensor<T> padded = workspace.view(rows * channels, {m * padded_image});
    pad_for_direct(x.view(n0 * image, {m * image}), m, height, width, padded);
    Tensor<T> y_chunk = y.view(n0 * channels * out_area, {m * channels * out_area});
    launch(*context_, direct,
           cl::NDRange(channels / direct_vector_width(channels), output_tiles(width), m * out[2]),
           as_int(shape_.in_channels), as_int(height + 2 * shape_.padding), as_int(padded_width(width)),
           as_int(channels), as_int(out[2]), as_int(out[3]), as_int(m), padded, weight_t, y_chunk);
  }
}

template <typename T>
void Conv2d<T>::weight_grad_direct(const Tensor<T>& x, const Tensor<T>& dz, size_t m, const Shape& out,
                                   Tensor<T>& workspace) {
  const size_t rows = shape_.col_rows(), channels = shape_.out_channels, out_area = out[2] * out[3];
  const size_t height = x.dim(2), width = x.dim(3);
  const size_t padded_image = padded_image_elements(height, width);
  Tensor<T> dz_t = workspace.view(0, {m, out_area, channels});
  Tensor<T> partial = workspace.view(m * out_area * channels, {m, rows, channels});
  Tensor<T> padded = workspace.view(m * (out_area + rows) * channels, {m * padded_image});
  pad_for_direct(x, m, height, width, padded);
  launch(*context_, context_->kernel("conv", "transpose_planes", geometry_options()),
         cl::NDRange(out_area, channels, m), as_int(m), as_int(channels), as_int(out_area), dz, dz_t);
  launch(*context_, context_->kernel("conv", "conv_direct_weight_grad", direct_options(shape_.out_channels)),
         cl::NDRange(channels / direct_vector_width(channels), shape_.in_channels * shape_.kernel, m),
         as_int(shape_.in_channels), as_int(height + 2 * shape_.padding), as_int(padded_width(width)),
         as_int(channels), as_int(out[2]), as_int(out[3]), padded, dz_t, partial);
  launch(*context_, context_->kernel("conv", "conv_direct_weight_grad_sum", geometry_options()),
         cl::NDRange(rows, channels), as_int(rows), as_int(channels), as_int(m), partial, weight_.grad);
}

template <typename T>
void Conv2d<T>::forward_into(const Tensor<T>& x, Tensor<T>& y, Tensor<T>& workspace, Tensor<T>* kept_col) {
  const Shape out = output_shape(x.shape());
  expect_shape(name_, "output", y, out);
  if (!builds_columns(x.dim(2), x.dim(3))) {
    if (kept_col) fail("convolution '{}': the direct path builds no column matrix to keep", name_);
    forward_direct(x, y, workspace);
    bias_activation_forward<T>(y, has_bias() ? &bias_.value : nullptr, shape_.out_channels, out[2] * out[3], leaky_relu_);
    return;
  }
  const size_t batch = out[0], height = x.dim(2), width = x.dim(3), out_area = out[2] * out[3];
  const size_t rows = shape_.col_rows(), channels = shape_.out_channels, image = shape_.in_channels * height * width;
  const size_t chunk = chunk_for(workspace, kept_col, x.shape());
  cl::Kernel& swap_axes = context_->kernel("conv", "swap_leading_axes", geometry_options());
  for (size_t n0 = 0; n0 < batch; n0 += chunk) {
    const size_t m = std::min(chunk, batch - n0), columns = m * out_area;
    Tensor<T> col = kept_col ? kept_col->view(0, {rows, columns}) : workspace.view(0, {rows, columns});
    Tensor<T> product = workspace.view(kept_col ? 0 : rows * columns, {channels, columns});
    im2col(x.view(n0 * image, {m * image}), m, height, width, out, col);
    gemm<T>(Transpose::kNo, Transpose::kNo, channels, columns, rows, T(1), weight_.value, rows, col, columns, T(0),
            product, columns);
    Tensor<T> y_chunk = y.view(n0 * channels * out_area, {m * channels * out_area});
    // (O, m, OHW) -> (m, O, OHW)
    launch(*context_, swap_axes, cl::NDRange(items_of_16(out_area), m, channels), as_int(channels), as_int(m),
           as_int(out_area), product, y_chunk);
  }
  bias_activation_forward<T>(y, has_bias() ? &bias_.value : nullptr, channels, out_area, leaky_relu_);
}

template <typename T>
void Conv2d<T>::backward_from(const Tensor<T>& x, const Tensor<T>& y, Tensor<T>& dy, Tensor<T>* dx,
                              Tensor<T>& workspace, Tensor<T>* kept_col) {
  const Shape out = output_shape(x.shape());
  expect_shape(name_, "output", y, out);
  expect_shape(name_, "output gradient", dy, out);
  if (dx) expect_shape(name_, "input gradient", *dx, x.shape());
  const size_t batch = out[0], height = x.dim(2), width = x.dim(3), out_area = out[2] * out[3];
  const bool columns_path = builds_columns(height, width);
  if (kept_col && !columns_path) fail("convolution '{}': the direct path kept no column matrix", name_);
  const size_t rows = shape_.col_rows(), channels = shape_.out_channels, image = shape_.in_channels * height * width;
  const size_t chunk = chunk_for(workspace, kept_col, x.shape());

  if (leaky_relu_) leaky_relu_backward<T>(dy, y, dy);  // dy now holds dz, the pre-activation gradient
  if (has_bias()) bias_grad_accumulate<T>(dy, batch, channels, out_area, bias_.grad);

  cl::Kernel& swap_axes = context_->kernel("conv", "swap_leading_axes", geometry_options());
  cl::Kernel& col2im = context_->kernel("conv", "col2im", geometry_options());
  for (size_t n0 = 0; n0 < batch; n0 += chunk) {
    const size_t m = std::min(chunk, batch - n0), columns = m * out_area;
    const Tensor<T> dy_chunk = dy.view(n0 * channels * out_area, {m * channels * out_area});
    const Tensor<T> x_chunk = x.view(n0 * image, {m, shape_.in_channels, height, width});
    if (!columns_path) {
      weight_grad_direct(x_chunk, dy_chunk, m, {m, channels, out[2], out[3]}, workspace);
      if (!dx) continue;
      Tensor<T> dx_chunk = dx->view(n0 * image, {m * image});
      input_grad_direct(dy_chunk, m, height, width, out, dx_chunk, workspace);
      continue;
    }
    Tensor<T> col = kept_col ? kept_col->view(0, {rows, columns}) : workspace.view(0, {rows, columns});
    Tensor<T> dz = workspace.view(kept_col ? 0 : rows * columns, {channels, columns});
    // (m, O, OHW) -> (O, m, OHW)
    launch(*context_, swap_axes, cl::NDRange(items_of_16(out_area), channels, m), as_int(m), as_int(channels),
           as_int(out_area), dy_chunk, dz);
    // dW += dz (O × m·OHW) · col^T (m·OHW × CKK); chunks are added in order.
    if (!kept_col) im2col(x_chunk, m, height, width, out, col);
    gemm<T>(Transpose::kNo, Transpose::kYes, channels, rows, columns, T(1), dz, columns, col, columns, T(1),
            weight_.grad, rows);
    if (!dx) continue;
    // dcol = W^T (CKK × O) · dz (O × m·OHW), then gathered back onto the images.
    gemm<T>(Transpose::kYes, Transpose::kNo, rows, columns, channels, T(1), weight_.value, rows, dz, columns, T(0), col,
            columns);
    Tensor<T> dx_chunk = dx->view(n0 * image, {m * image});
    launch(*context_, col2im,
           cl::NDRange(items_of_16((width + shape_.stride - 1) / shape_.stride), height, shape_.in_channels * m * shape_.stride),
           as_int(shape_.in_channels), as_int(height), as_int(width), as_int(out[2]), as_int(out[3]), as_int(m), col,
           dx_chunk);
  }
}

template <typename T>
size_t Conv2d<T>::planned_elements(const Shape& x, bool) const {
  const size_t y = element_count(output_shape(x));
  if (shares_workspace_) return y;
  const size_t needed = workspace_elements(x[0], x[2], x[3], workspace_limit_), held = workspace_ ? workspace_->numel() : 0;
  return y + (needed > held ? needed : 0);  // forward replaces a smaller workspace by one of `needed`
}

template <typename T>
const Tensor<T>& Conv2d<T>::forward(const Tensor<T>& x, const Pass&) {
  const Shape out = output_shape(x.shape());
  if (y_.shape() != out) y_ = Tensor<T>(*context_, out);
  const size_t needed = workspace_elements(x.dim(0), x.dim(2), x.dim(3), workspace_limit_);
  if (!workspace_) workspace_ = std::make_shared<Tensor<T>>();
  if (workspace_->numel() < needed) *workspace_ = Tensor<T>(*context_, {needed});
  const bool keep = keep_columns_ && builds_columns(x.dim(2), x.dim(3));
  if (keep && kept_col_.numel() != col_elements(x.shape())) kept_col_ = Tensor<T>(*context_, {col_elements(x.shape())});
  if (!keep) kept_col_ = Tensor<T>();
  x_ = x;
  forward_into(x, y_, *workspace_, keep ? &kept_col_ : nullptr);
  kept_valid_ = keep;
  return y_;
}

template <typename T>
void Conv2d<T>::backward(Tensor<T>& dy, Tensor<T>* dx) {
  if (x_.empty()) fail("convolution '{}': backward called before forward", name_);
  backward_from(x_, y_, dy, dx, *workspace_, kept_valid_ ? &kept_col_ : nullptr);
  kept_valid_ = false;  // backward consumed it
}

template class Conv2d<float>;
template class Conv2d<double>;

}  // namespace magicvo
