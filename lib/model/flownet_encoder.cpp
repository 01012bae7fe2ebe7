#include "model/flownet_encoder.hpp"

#include "core/error.hpp"

#include <algorithm>
#include <cmath>

namespace magicvo {

namespace {
struct LayerSpec {
  const char* name;
  size_t channels, kernel, stride, padding;
};
constexpr LayerSpec kFlowNetS[] = {
    {"conv1", 64, 7, 2, 3},    {"conv2", 128, 5, 2, 2},   {"conv3", 256, 5, 2, 2},  {"conv3_1", 256, 3, 1, 1},
    {"conv4", 512, 3, 2, 1},   {"conv4_1", 512, 3, 1, 1}, {"conv5", 512, 3, 2, 1},  {"conv5_1", 512, 3, 1, 1},
    {"conv6", 1024, 3, 2, 1},  {"conv6_1", 1024, 3, 1, 1},
};
}  // namespace

template <typename T>
FlowNetEncoder<T>::FlowNetEncoder(Context& context, const EncoderConfig& config) : context_(&context), config_(config) {
  if (!(config.width_multiplier > 0)) fail("encoder: width multiplier must be positive, got {}", config.width_multiplier);
  const size_t count = config.conv6_1 ? 10 : 9;
  size_t in_channels = config.input_channels;
  for (size_t i = 0; i < count; ++i) {
    const LayerSpec& spec = kFlowNetS[i];
    const size_t channels =
        std::max<size_t>(1, static_cast<size_t>(std::lround(spec.channels * config.width_multiplier)));
    const bool activation = i + 1 < count || config.final_activation;
    names_.push_back(spec.name);
    layers_.push_back(std::make_unique<Conv2d<T>>(
        context, std::string(spec.name) + ".0", Conv2dShape{in_channels, channels, spec.kernel, spec.stride, spec.padding},
        activation));
    in_channels = channels;
  }
}

template <typename T>
ParameterList<T> FlowNetEncoder<T>::parameters() {
  ParameterList<T> list;
  for (auto& layer : layers_)
    for (auto* p : layer->parameters()) list.push_back(p);
  return list;
}

template <typename T>
void FlowNetEncoder<T>::init_default(HostRandom& random) {
  for (auto& layer : layers_) {
    if (config_.init == EncoderInit::kFlowNet)
      layer->init_kaiming(random, 0.1);
    else
      layer->init_default(random);
  }
}

template <typename T>
Shape FlowNetEncoder<T>::output_shape(const Shape& input) const {
  Shape shape = input;
  for (const auto& layer : layers_) shape = layer->output_shape(shape);
  return shape;
}

template <typename T>
size_t FlowNetEncoder<T>::feature_size(size_t height, size_t width) const {
  const Shape out = output_shape({1, config_.input_channels, height, width});
  return out[1] * out[2] * out[3];
}

template <typename T>
void FlowNetEncoder<T>::allocate(const Shape& input) {
  if (input == input_shape_) return;
  outputs_.clear();
  gradients_.clear();
  kept_cols_.clear();
  kept_cols_valid_ = false;
  Shape shape = input;
  size_t workspace = 0, kept_bytes = 0;
  bool keeping = true;
  for (const auto& layer : layers_) {
    workspace = std::max(workspace, layer->workspace_elements(shape[0], shape[2], shape[3]));
    const size_t col_elements = layer->col_elements(shape);
    // A kept column matrix needs the whole batch's product in the workspace. Layers on the direct
    // path build none, and the layers after them may still keep theirs.
    const bool builds_columns = layer->builds_columns(shape[2], shape[3]);
    if (builds_columns)
      keeping = keeping && kept_bytes + col_elements * sizeof(T) <= kKeptColumnBytes &&
                layer->product_elements(shape) <= workspace;
    const bool keep = keeping && builds_columns;
    kept_cols_.push_back(keep ? Tensor<T>(*context_, {col_elements}) : Tensor<T>());
    if (keep) kept_bytes += col_elements * sizeof(T);
    shape = layer->output_shape(shape);
    outputs_.emplace_back(*context_, shape);
    gradients_.emplace_back(*context_, shape);
  }
  workspace_ = Tensor<T>(*context_, {workspace});
  input_shape_ = input;
}

template <typename T>
const Tensor<T>& FlowNetEncoder<T>::forward(const Tensor<T>& x) {
  allocate(x.shape());
  input_ = x;
  for (size_t i = 0; i < layers_.size(); ++i)
    layers_[i]->forward(i == 0 ? x : outputs_[i - 1], outputs_[i], workspace_,
                        kept_cols_[i].empty() ? nullptr : &kept_cols_[i]);
  kept_cols_valid_ = true;
  return outputs_.back();
}

template <typename T>
void FlowNetEncoder<T>::backward(Tensor<T>& dy, Tensor<T>* dx, const GradientsReady<T>& ready) {
  if (input_.empty()) fail("encoder: backward called before forward");
  if (dy.shape() != outputs_.back().shape())
    fail("encoder: output gradient has shape {}, the output {}", shape_string(dy.shape()),
         shape_string(outputs_.back().shape()));
  for (size_t i = layers_.size(); i-- > 0;) {
    Tensor<T>& upstream = i + 1 == layers_.size() ? dy : gradients_[i];
    const Tensor<T>& layer_input = i == 0 ? input_ : outputs_[i - 1];
    Tensor<T>* input_grad = i == 0 ? dx : &gradients_[i - 1];
    Tensor<T>* kept = kept_cols_valid_ && !kept_cols_[i].empty() ? &kept_cols_[i] : nullptr;
    layers_[i]->backward(layer_input, outputs_[i], upstream, input_grad, workspace_, kept);
    if (ready) ready(layers_[i]->parameters());
  }
  kept_cols_valid_ = false;  // backward consumed them
}

template class FlowNetEncoder<float>;
template class FlowNetEncoder<double>;

}  // namespace magicvo
