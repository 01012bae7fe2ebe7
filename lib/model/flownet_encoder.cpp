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
  // FlowNetS's widest layer (1024 channels) times 64: far past any device's memory, and every
  // layer's channel count then fits the kernels' int arguments.
  constexpr double kMaxWidthMultiplier = 64;
  if (!(config.width_multiplier > 0) || !(config.width_multiplier <= kMaxWidthMultiplier))
    fail("encoder: width multiplier {} is outside (0, {}] (FlowNetS's channels times it)", config.width_multiplier,
         kMaxWidthMultiplier);
  const size_t count = config.conv6_1 ? 10 : 9;
  size_t in_channels = config.input_channels;
  for (size_t i = 0; i < count; ++i) {
    const LayerSpec& spec = kFlowNetS[i];
    const size_t channels =
        std::max<size_t>(1, static_cast<size_t>(std::lround(spec.channels * config.width_multiplier)));
    const bool activation = i + 1 < count || config.final_activation;
    names_.push_back(spec.name);
    const Conv2dShape shape{in_channels, channels, spec.kernel, spec.stride, spec.padding};
    const bool norm = config.batch_norm;  // the activation then follows the norm
    convs_.push_back(&layers_.add(
        std::make_unique<Conv2d<T>>(context, std::string(spec.name) + ".0", shape, activation && !norm, !norm)));
    convs_.back()->share_workspace(workspace_);
    if (norm)
      norms_.push_back(
          &layers_.add(std::make_unique<BatchNorm<T>>(context, std::string(spec.name) + ".1", channels, activation)));
    in_channels = channels;
  }
}

template <typename T>
void FlowNetEncoder<T>::init_default(HostRandom& random) {
  for (auto* layer : convs_) {
    if (config_.init == EncoderInit::kFlowNet)
      layer->init_kaiming(random, 0.1);
    else
      layer->init_default(random);
  }
  for (auto* norm : norms_) norm->init_default(random);
}

template <typename T>
Shape FlowNetEncoder<T>::output_shape(const Shape& input) const {
  return layers_.output_shape(input);
}

template <typename T>
size_t FlowNetEncoder<T>::feature_size(size_t height, size_t width) const {
  const Shape out = output_shape({1, config_.input_channels, height, width});
  return out[1] * out[2] * out[3];
}

template <typename T>
typename FlowNetEncoder<T>::Layout FlowNetEncoder<T>::layout(const Shape& input) const {
  Layout layout;
  Shape shape = input;
  size_t kept_bytes = 0;
  bool keeping = true;
  for (auto* layer : convs_) {
    layout.workspace = std::max(layout.workspace, layer->workspace_elements(shape[0], shape[2], shape[3], layer->workspace_limit()));
    const size_t col_elements = layer->col_elements(shape);
    // A kept column matrix needs the whole batch's product in the workspace. Layers on the direct
    // path build none, and the layers after them may still keep theirs.
    const bool builds_columns = layer->builds_columns(shape[2], shape[3]);
    if (builds_columns)
      keeping = keeping && kept_bytes + col_elements * sizeof(T) <= kKeptColumnBytes &&
                col_elements * sizeof(T) <= context_->info().max_allocation_bytes &&
                layer->product_elements(shape) <= layout.workspace;
    const bool keep = keeping && builds_columns;
    layout.keep.push_back(keep);
    if (keep) kept_bytes += col_elements * sizeof(T), layout.kept_elements += col_elements;
    shape = layer->output_shape(shape);
  }
  return layout;
}

template <typename T>
void FlowNetEncoder<T>::configure(const Shape& input) {
  if (input == input_shape_) return;
  const Layout chosen = layout(input);
  for (size_t i = 0; i < convs_.size(); ++i) convs_[i]->set_keep_columns(chosen.keep[i]);
  *workspace_ = Tensor<T>(*context_, {chosen.workspace});
  input_shape_ = input;
}

template <typename T>
size_t FlowNetEncoder<T>::planned_elements(const Shape& input, bool training) const {
  const Layout chosen = layout(input);
  return chosen.workspace + chosen.kept_elements + layers_.planned_elements(input, training);
}

template <typename T>
const Tensor<T>& FlowNetEncoder<T>::forward(const Tensor<T>& x, const Pass& pass) {
  configure(x.shape());
  return layers_.forward(x, pass);
}

template class FlowNetEncoder<float>;
template class FlowNetEncoder<double>;

}  // namespace magicvo
