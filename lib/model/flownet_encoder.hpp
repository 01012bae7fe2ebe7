#pragma once
// The FlowNetS encoder of the paper's Table 1: conv1 7×7/2 64, conv2 5×5/2 128, conv3 5×5/2 256,
// conv3_1 3×3/1 256, conv4 3×3/2 512, conv4_1 3×3/1 512, conv5 3×3/2 512, conv5_1 3×3/1 512,
// conv6 3×3/2 1024, and optionally conv6_1 3×3/1 1024; each conv + bias + LeakyReLU(0.1), as in
// FlowNetPytorch (whose parameter names, `conv1.0.weight` ..., it keeps). A width multiplier
// scales every layer's channels, and any input size works, so small configurations train fast.
#include <memory>
#include <string>
#include <vector>

#include "layers/batch_norm.hpp"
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
  // FlowNetS-BN (DeepVO's encoder): each convolution without bias, then batch norm, then the
  // LeakyReLU; the norms are named "<layer>.1" (conv1.1.weight, conv1.1.running_mean, ...).
  bool batch_norm = false;
  EncoderInit init = EncoderInit::kFlowNet;
};

template <typename T>
class FlowNetEncoder final : public Module<T> {
 public:
  FlowNetEncoder(Context& context, const EncoderConfig& config);

  const EncoderConfig& config() const { return config_; }
  size_t layer_count() const { return convs_.size(); }
  Conv2d<T>& layer(size_t i) { return *convs_[i]; }
  const std::string& layer_name(size_t i) const { return names_[i]; }  // "conv3_1"
  void append_state(std::vector<StateTensor<T>>& state) override { layers_.append_state(state); }
  // The initialisation config().init names, layer by layer from conv1.
  void init_default(HostRandom& random) override;

  Shape output_shape(const Shape& input) const override;  // (N, 6, H, W) -> (N, C6, H/64, W/64)
  size_t feature_size(size_t height, size_t width) const;  // C6 * H6 * W6 per image

  // Every layer on x (N, C, H, W); the data's gradient dx is rarely wanted (null: conv1 then skips
  // its col2im).
  const Tensor<T>& forward(const Tensor<T>& x, const Pass& pass) override;
  void backward(Tensor<T>& dy, Tensor<T>* dx) override { layers_.backward(dy, dx); }
  // The shared workspace, the kept column matrices (as configure will choose them) and the layers' own.
  size_t planned_elements(const Shape& input, bool training) const override;
  void append_activation_signs(std::vector<uint8_t>& signs) const override { layers_.append_activation_signs(signs); }
  // Told after each layer's backward, from the last, with that layer's parameters.
  void set_gradients_ready(GradientsReady<T> ready) { layers_.set_gradients_ready(std::move(ready)); }

 private:
  // For an input shape: the layers' shared workspace, and which layers keep their column matrices.
  struct Layout {
    size_t workspace = 0;
    std::vector<bool> keep;  // per layer of convs_
    size_t kept_elements = 0;
  };
  Layout layout(const Shape& input) const;
  // For a new input shape: the layout, and the workspace allocated.
  void configure(const Shape& input);

  Context* context_;
  EncoderConfig config_;
  std::vector<std::string> names_;
  Sequential<T> layers_;
  std::vector<Conv2d<T>*> convs_;     // layers_' convolutions
  std::vector<BatchNorm<T>*> norms_;  // and their batch norms, with config_.batch_norm
  Shape input_shape_;
  std::shared_ptr<Tensor<T>> workspace_ = std::make_shared<Tensor<T>>();
  // Forward keeps the column matrices of the layers from conv1 on while they fit kKeptColumnBytes,
  // so that backward does not build them again.
  static constexpr size_t kKeptColumnBytes = size_t(256) << 20;
};

extern template class FlowNetEncoder<float>;
extern template class FlowNetEncoder<double>;

}  // namespace magicvo
