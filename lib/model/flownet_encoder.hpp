#pragma once
// The FlowNetS encoder of the paper's Table 1: conv1 7×7/2 64, conv2 5×5/2 128, conv3 5×5/2 256,
// conv3_1 3×3/1 256, conv4 3×3/2 512, conv4_1 3×3/1 512, conv5 3×3/2 512, conv5_1 3×3/1 512,
// conv6 3×3/2 1024, and optionally conv6_1 3×3/1 1024; each conv + bias + LeakyReLU(0.1), as in
// FlowNetPytorch (whose parameter names, `conv1.0.weight` ..., it keeps). A width multiplier
// scales every layer's channels, and any input size works, so small configurations train fast.
#include <memory>
#include <string>
#include <vector>

#include "layers/conv2d.hpp"

namespace magicvo {

// The convolutions' initialisation: FlowNetPytorch's kaiming normal, or nn.Conv2d's default.
enum class EncoderInit { kFlowNet, kPyTorch };
inline constexpr EnumNames<EncoderInit, 2> kEncoderInitNames{{{EncoderInit::kFlowNet, "flownet"}, {EncoderInit::kPyTorch, "pytorch"}}};
constexpr const auto& enum_names(EncoderInit) { return kEncoderInitNames; }

struct EncoderConfig {
  size_t input_channels = 6;      // two stacked RGB frames
  double width_multiplier = 1.0;  // channels = max(1, round(multiplier * FlowNetS channels))
  bool conv6_1 = false;           // FlowNetS has it; the paper's Table 1 stops at conv6
  bool final_activation = true;   // LeakyReLU after the last layer (FlowNetS: yes)
  EncoderInit init = EncoderInit::kFlowNet;
};

template <typename T>
class FlowNetEncoder {
 public:
  FlowNetEncoder(Context& context, const EncoderConfig& config);

  const EncoderConfig& config() const { return config_; }
  size_t layer_count() const { return layers_.size(); }
  Conv2d<T>& layer(size_t i) { return *layers_[i]; }
  const std::string& layer_name(size_t i) const { return names_[i]; }  // "conv3_1"
  ParameterList<T> parameters();
  // The initialisation config().init names, layer by layer from conv1.
  void init_default(HostRandom& random);

  Shape output_shape(const Shape& input) const;  // (N, 6, H, W) -> (N, C6, H/64, W/64)
  size_t feature_size(size_t height, size_t width) const;  // C6 * H6 * W6 per image

  // Runs every layer on x (N, C, H, W), keeping each layer's output for backward. The result is
  // the last layer's output, valid until the next forward.
  const Tensor<T>& forward(const Tensor<T>& x);
  // From the gradient of the last output (consumed): adds every parameter's gradient, and writes
  // dx when non-null (the data's gradient is rarely wanted: conv1 then skips its col2im).
  void backward(Tensor<T>& dy, Tensor<T>* dx = nullptr, const GradientsReady<T>& ready = {});

  // The outputs of the last forward pass, layer by layer (for kink detection and inspection).
  const std::vector<Tensor<T>>& activations() const { return outputs_; }

 private:
  void allocate(const Shape& input);

  Context* context_;
  EncoderConfig config_;
  std::vector<std::string> names_;
  std::vector<std::unique_ptr<Conv2d<T>>> layers_;
  Shape input_shape_;
  Tensor<T> input_;  // the last forward's input (shares the caller's buffer)
  std::vector<Tensor<T>> outputs_, gradients_;
  Tensor<T> workspace_;
  // Column matrices that forward keeps for backward, layer by layer from conv1 while they fit
  // kKeptColumnBytes (an empty tensor: rebuilt in backward); valid from a forward to the next
  // backward, which consumes them.
  static constexpr size_t kKeptColumnBytes = size_t(256) << 20;
  std::vector<Tensor<T>> kept_cols_;
  bool kept_cols_valid_ = false;
};

extern template class FlowNetEncoder<float>;
extern template class FlowNetEncoder<double>;

}  // namespace magicvo
