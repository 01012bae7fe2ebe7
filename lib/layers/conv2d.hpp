#pragma once
// 2-D convolution over NCHW batches, square kernels, any stride and padding, with bias and an
// optional fused LeakyReLU: y = act(W * x + b). Forward, backward-data, backward-weight and bias
// gradient, by im2col/col2im (kernels/conv.cl) and GEMM, or, for layers with few output channels,
// by direct kernels (ConvAlgorithm), through a workspace that a stack of layers can share
// (share_workspace). As many images as the workspace holds go
// through one GEMM: per image GEMMs are small (a deep layer has a few output pixels) and each
// launch costs more than its arithmetic there. No atomics anywhere: the same inputs and workspace
// size give the same bits on the same device.
#include <algorithm>
#include <optional>
#include <string>

#include "core/enum_names.hpp"
#include "layers/module.hpp"

namespace magicvo {

struct Conv2dShape {
  size_t in_channels = 0, out_channels = 0, kernel = 1, stride = 1, padding = 0;

  size_t output_extent(size_t input) const;  // (input + 2*padding - kernel) / stride + 1
  size_t col_rows() const { return in_channels * kernel * kernel; }
  std::string to_string() const;  // "64->128 k5 s2 p2"
};

// How a layer computes its three products. kColumns: im2col and one GEMM for forward and the weight
// gradient, a GEMM and col2im for the input gradient. kDirect: kernels/conv.cl's conv_direct_*
// kernels on zero-padded copies, no column matrix. With few output channels the column matrix is
// many times the images' size and a GEMM pads its few rows to whole tiles, so those passes are
// bound by memory; the direct kernels read the images and write the result once.
enum class ConvAlgorithm { kColumns, kDirect };
inline constexpr EnumNames<ConvAlgorithm, 2> kConvAlgorithmNames{
    {{ConvAlgorithm::kColumns, "columns"}, {ConvAlgorithm::kDirect, "direct"}}};
constexpr const auto& enum_names(ConvAlgorithm) { return kConvAlgorithmNames; }

// kDirect for strided layers of at most 64 output channels whose output gradient for one image,
// channel-last, fits 256 KiB (the weight gradient kernel streams it once per (c, kh) and needs it in
// a core's cache), kColumns for the rest: measured per layer on PoCL, see the README's encoder
// section. $MAGICVO_CONV_ALGORITHM=columns or direct overrides it for a run.
ConvAlgorithm default_conv_algorithm(const Conv2dShape& shape, size_t out_area, size_t element_bytes);

template <typename T>
class Conv2d final : public Module<T> {
 public:
  // `name` prefixes the parameter names: "conv1.0" gives "conv1.0.weight" (O, I, K, K) and
  // "conv1.0.bias" (O), FlowNetPytorch's names. Without a bias (before a batch norm) there is no
  // "conv1.0.bias".
  Conv2d(Context& context, std::string name, Conv2dShape shape, bool leaky_relu, bool has_bias = true);

  const Conv2dShape& shape() const { return shape_; }
  // The algorithm for inputs of height × width: the one set_algorithm chose, else the default.
  ConvAlgorithm algorithm(size_t height, size_t width) const;
  void set_algorithm(ConvAlgorithm algorithm) { forced_algorithm_ = algorithm; }
  // Whether forward builds a column matrix that backward could reuse (see forward's kept_col).
  bool builds_columns(size_t height, size_t width) const {
    return algorithm(height, width) == ConvAlgorithm::kColumns;
  }
  bool leaky_relu() const { return leaky_relu_; }
  Parameter<T>& weight() { return weight_; }
  bool has_bias() const { return !bias_.value.empty(); }
  Parameter<T>& bias() { return bias_; }
  void append_state(std::vector<StateTensor<T>>& state) override {
    append_parameter(state, weight_);
    if (has_bias()) append_parameter(state, bias_);
  }

  // PyTorch's default for Conv2d: weight and bias ~ U(-1/sqrt(fan_in), 1/sqrt(fan_in)).
  void init_default(HostRandom& random) override;
  // FlowNetPytorch's: kaiming_normal_(weight, a) with a = the LeakyReLU slope, i.e.
  // weight ~ N(0, 2 / ((1 + a^2) fan_in)), and bias 0. Keeps the activations' scale through a deep
  // stack, where the default above shrinks it by about 3x in variance per layer.
  void init_kaiming(HostRandom& random, double a = 0.1);

  Shape output_shape(const Shape& input) const override;  // (N, C, H, W) -> (N, O, OH, OW)
  // Elements a workspace needs to take `batch` images of height × width at once, or as many of them
  // as fit in `limit` elements (at least one image).
  static constexpr size_t kDefaultWorkspaceLimit = size_t(1) << 25;  // 128 MiB of floats
  size_t workspace_elements(size_t batch, size_t height, size_t width, size_t limit = kDefaultWorkspaceLimit) const;

  // Shares `workspace` with other layers (an encoder's): forward grows it to what this layer needs,
  // and the images per GEMM follow from its size. Without it the layer has one of its own.
  void share_workspace(std::shared_ptr<Tensor<T>> workspace) {
    workspace_ = std::move(workspace);
    shares_workspace_ = true;
  }
  // The most elements forward grows the workspace to (at least one image's worth): fewer images per GEMM.
  // Never more than one buffer on the device may hold (CL_DEVICE_MAX_MEM_ALLOC_SIZE).
  void set_workspace_limit(size_t elements) { workspace_limit_ = std::min(elements, device_workspace_limit()); }
  size_t workspace_limit() const { return workspace_limit_; }
  // Keeps forward's whole-batch column matrix for backward, which then does not build it again (a
  // memory-for-time trade the encoder makes within a budget; only when builds_columns).
  void set_keep_columns(bool keep) { keep_columns_ = keep; }

  // y and the growth of its own workspace. A shared workspace and kept columns are the owner's to
  // plan: only an owner (the encoder) shares a workspace or keeps columns.
  size_t planned_elements(const Shape& x, bool training) const override;
  // y = act(conv(x) + b), x (N, C, H, W).
  const Tensor<T>& forward(const Tensor<T>& x, const Pass& pass) override;
  // Adds to weight().grad and bias().grad, and writes dx when it is non-null. dy is overwritten with
  // the gradient before the activation.
  void backward(Tensor<T>& dy, Tensor<T>* dx) override;
  void append_activation_signs(std::vector<uint8_t>& signs) const override {
    if (leaky_relu_) append_signs(y_, signs);
  }
  // Elements of the whole batch's column matrix, and of its channel-major product, for input shape x.
  size_t col_elements(const Shape& x) const;
  size_t product_elements(const Shape& x) const;

 private:
  // The two passes on explicit buffers; kept_col (col_elements(x)) is forward's kept column matrix,
  // which backward consumes (it holds the input gradient's columns afterwards).
  void forward_into(const Tensor<T>& x, Tensor<T>& y, Tensor<T>& workspace, Tensor<T>* kept_col);
  void backward_from(const Tensor<T>& x, const Tensor<T>& y, Tensor<T>& dy, Tensor<T>* dx, Tensor<T>& workspace,
                     Tensor<T>* kept_col);
  std::string geometry_options() const;
  // geometry_options, the direct kernels' tile and the vector width for `vector_channels` channels.
  std::string direct_options(size_t vector_channels) const;
  // Workspace elements per image: the column matrix and the channel-major GEMM output, or for the
  // direct path, whichever is more of those and the channel-last gradient with its partial sums.
  size_t workspace_per_image(size_t height, size_t width) const;
  void forward_direct(const Tensor<T>& x, Tensor<T>& y, Tensor<T>& workspace);
  static constexpr size_t kDirectTile = 8;  // outputs of a row per work-item of conv_direct_forward
  size_t padded_width(size_t width) const;
  size_t output_tiles(size_t width) const;                        // conv_direct_forward's tiles of a row
  size_t padded_image_elements(size_t height, size_t width) const;  // one image's padded copy
  struct DzPadding {
    size_t left, width;
  };
  DzPadding dz_padding(size_t width) const;
  size_t input_tiles(size_t width) const;  // conv_direct_input_grad's tiles of one row's phase
  // Writes dx (m images) from the pre-activation gradient dz (m, O, OH, OW).
  void input_grad_direct(const Tensor<T>& dz, size_t m, size_t height, size_t width, const Shape& out, Tensor<T>& dx,
                         Tensor<T>& workspace);
  // `padded` (m, C, H + 2*padding, padded_width(W)) from m images (m, C, H, W).
  void pad_for_direct(const Tensor<T>& images, size_t m, size_t height, size_t width, Tensor<T>& padded);
  // Adds the weight gradient of `m` images from the pre-activation gradient dz (m, O, OH, OW).
  void weight_grad_direct(const Tensor<T>& x, const Tensor<T>& dz, size_t m, const Shape& out, Tensor<T>& workspace);
  size_t chunk_for(const Tensor<T>& workspace, const Tensor<T>* kept_col, const Shape& x) const;
  // Images per GEMM that `workspace` holds; fails naming the layer when not even one.
  size_t images_per_chunk(const Tensor<T>& workspace, size_t height, size_t width) const;
  // col (C*K*K, images*OH*OW) from `images` images (images, C, H, W).
  void im2col(const Tensor<T>& images_in, size_t images, size_t height, size_t width, const Shape& out, Tensor<T>& col);

  Context* context_;
  std::string name_;
  Conv2dShape shape_;
  bool leaky_relu_;
  std::optional<ConvAlgorithm> forced_algorithm_;
  Parameter<T> weight_, bias_;
  Tensor<T> x_, y_;  // the last forward's input (a view of the caller's) and output
  std::shared_ptr<Tensor<T>> workspace_;
  bool shares_workspace_ = false;  // an owner's (the encoder's), which that owner sizes and plans
  size_t device_workspace_limit() const {
    return std::max<size_t>(1, context_->info().max_allocation_bytes / sizeof(T));
  }
  size_t workspace_limit_ = kDefaultWorkspaceLimit;  // then clamped to the device's (constructor)
  bool keep_columns_ = false, kept_valid_ = false;
  Tensor<T> kept_col_;
};

extern template class Conv2d<float>;
extern template class Conv2d<double>;

}  // namespace magicvo
