#include "model/magicvo.hpp"

#include <algorithm>
#include <cmath>

#include "core/error.hpp"
#include "runtime/launch.hpp"

namespace magicvo {

namespace {
EncoderConfig encoder_config(const ModelConfig& config) {
  EncoderConfig encoder = config.encoder;
  encoder.input_channels = 2 * config.frame_channels;
  return encoder;
}

// The Bi-LSTM's and the head's parameters, values and gradients, against the device's memory
// before any of them is allocated (at the paper's size they are 99 % of the model); returns
// `feature_size` for the constructor's initialiser list.
template <typename T>
size_t with_memory_checked(Context& context, const ModelConfig& config, size_t feature_size) {
  const uint64_t h = config.lstm_hidden, directions = config.lstm_bidirectional ? 2 : 1;
  uint64_t parameters = 0;
  for (size_t l = 0; l < config.lstm_layers; ++l) {
    const uint64_t in = l == 0 ? feature_size : directions * h;
    parameters += directions * (4 * h * in + 4 * h * h + 8 * h);
  }
  const uint64_t head_in = directions * h, hidden = config.head_hidden;
  parameters += hidden ? head_in * hidden + hidden + kPoseSize * hidden + kPoseSize : head_in * kPoseSize + kPoseSize;
  context.check_allocation(2 * parameters * sizeof(T),
                           fmt::format("the model's LSTM and head ({} parameters, values and gradients)", parameters));
  return feature_size;
}
}  // namespace

template <typename T>
MagicVO<T>::MagicVO(Context& context, const ModelConfig& config)
    : context_(&context),
      config_(config),
      encoder_(context, encoder_config(config)),
      feature_size_(with_memory_checked<T>(context, config, encoder_.feature_size(config.input_height, config.input_width))),
      lstm_(context, "lstm",
            LstmConfig{feature_size_, config.lstm_hidden, config.lstm_layers, config.lstm_bidirectional, config.lstm_dropout}),
      head_dropout_(config.head_dropout),
      head_(context, "fc", lstm_.output_size(), config.head_hidden) {
  config_.encoder = encoder_config(config);
  pack_parameters(this->parameters());
}

template <typename T>
void MagicVO<T>::append_state(std::vector<StateTensor<T>>& state) {
  encoder_.append_state(state);
  lstm_.append_state(state);
  head_.append_state(state);
}

template <typename T>
void MagicVO<T>::set_input_normalization(const ChannelArray& mean, const ChannelArray& std) {
  for (size_t c = 0; c < mean.size(); ++c)
    if (!std::isfinite(mean[c]) || !std::isfinite(std[c]) || !(std[c] > 0))
      fail("model: input_mean, input_std of channel {} are {} and {}: they must be finite, the deviation positive", c,
           mean[c], std[c]);
  input_mean_ = mean, input_std_ = std;
}

template <typename T>
std::vector<ModelConstant> MagicVO<T>::constants() const {
  const auto& pose_mean = head_.output_mean();
  const auto& pose_std = head_.output_std();
  return {{"input_mean", {input_mean_.begin(), input_mean_.end()}},
          {"input_std", {input_std_.begin(), input_std_.end()}},
          {"pose_mean", {pose_mean.begin(), pose_mean.end()}},
          {"pose_std", {pose_std.begin(), pose_std.end()}}};
}

template <typename T>
void MagicVO<T>::set_constants(const std::vector<ModelConstant>& constants) {
  std::vector<ModelConstant> wanted = this->constants();
  for (auto& w : wanted) {
    const auto found = std::find_if(constants.begin(), constants.end(), [&](const ModelConstant& c) { return c.name == w.name; });
    if (found == constants.end()) fail("model: constant '{}' is not given", w.name);
    if (found->values.size() != w.values.size())
      fail("model: constant '{}' has {} values, the model's {}", w.name, found->values.size(), w.values.size());
    w.values = found->values;
  }
  ChannelArray mean, std;
  std::copy(wanted[0].values.begin(), wanted[0].values.end(), mean.begin());
  std::copy(wanted[1].values.begin(), wanted[1].values.end(), std.begin());
  set_input_normalization(mean, std);
  PoseVector pose_mean, pose_std;
  std::copy(wanted[2].values.begin(), wanted[2].values.end(), pose_mean.begin());
  std::copy(wanted[3].values.begin(), wanted[3].values.end(), pose_std.begin());
  head_.set_output_standardization(pose_mean, pose_std);
}

template <typename T>
size_t MagicVO<T>::parameter_count() {
  size_t count = 0;
  for (auto* p : this->parameters()) count += p->value.numel();
  return count;
}

template <typename T>
void MagicVO<T>::init_default(uint64_t seed) {
  HostRandom random(seed);
  init_default(random);
}

template <typename T>
void MagicVO<T>::init_default(HostRandom& random) {
  encoder_.init_default(random);
  lstm_.init_default(random);
  head_.init_default(random);
}

template <typename T>
void MagicVO<T>::zero_grad() {
  for (auto& run : contiguous_runs(this->parameters())) run.gradients.fill(T(0));  // packed: one run
}

template <typename T>
Shape MagicVO<T>::output_shape(const Shape& s) const {
  if (s.size() != 5 || s[1] < 2 || s[2] != config_.frame_channels || s[3] != config_.input_height ||
      s[4] != config_.input_width)
    fail("MagicVO: frames must be (B, T+1 >= 2, {}, {}, {}), got {}", config_.frame_channels, config_.input_height,
         config_.input_width, shape_string(s));
  return {s[0], s[1] - 1, kPoseSize};
}

template <typename T>
void MagicVO<T>::set_gradients_ready(GradientsReady<T> ready) {
  ready_ = ready;
  encoder_.set_gradients_ready(std::move(ready));
}

template <typename T>
void MagicVO<T>::append_activation_signs(std::vector<uint8_t>& signs) const {
  encoder_.append_activation_signs(signs);
  head_.append_activation_signs(signs);
}

template <typename T>
size_t MagicVO<T>::planned_elements(const Shape& frames, bool training) const {
  output_shape(frames);
  const size_t batch = frames[0], steps = frames[1] - 1, rows = batch * steps;
  const Shape pairs{rows, 2 * frames[2], frames[3], frames[4]}, sequence{batch, steps, lstm_.output_size()};
  return element_count(pairs) + rows * feature_size_ + rows * lstm_.output_size() +  // pairs_, dfeatures_, dlstm_
         encoder_.planned_elements(pairs, training && !encoder_frozen_) +
         lstm_.planned_elements({batch, steps, feature_size_}, training) +
         head_dropout_.planned_elements(sequence, training) +
         head_.planned_elements({rows, lstm_.output_size()}, training);
}

template <typename T>
const Tensor<T>& MagicVO<T>::forward(const Tensor<T>& frames, const Pass& pass) {
  output_shape(frames.shape());
  const Shape& s = frames.shape();
  const size_t batch = s[0], steps = s[1] - 1, channels = s[2], area = s[3] * s[4];
  if (batch != batch_ || steps != steps_) {
    pairs_ = Tensor<T>(*context_, {batch * steps, 2 * channels, s[3], s[4]});
    dfeatures_ = Tensor<T>(*context_, {batch, steps, feature_size_});
    dlstm_ = Tensor<T>(*context_, {batch, steps, lstm_.output_size()});
    batch_ = batch;
    steps_ = steps;
  }
  const Tensor<T>* features = nullptr;
  {
    ProfiledStage stage(*context_, "encoder forward");
    // Pair (b, t) stacks frames t and t+1 of window b, which lie next to each other: one copy each.
    const size_t pair = 2 * channels * area;
    for (size_t b = 0; b < batch; ++b)
      for (size_t t = 0; t < steps; ++t)
        pairs_.view((b * steps + t) * pair, {pair}).copy_from(frames.view((b * (steps + 1) + t) * channels * area, {pair}));
    // A frozen encoder runs as in evaluation: its batch norms keep their running statistics.
    features = &encoder_.forward(pairs_, encoder_frozen_ ? Pass::evaluation() : pass);
  }
  const Tensor<T>* sequence = nullptr;
  {
    ProfiledStage stage(*context_, "lstm forward");
    sequence = &lstm_.forward(features->reshaped({batch, steps, feature_size_}), pass);
  }
  ProfiledStage stage(*context_, "head forward");
  const Tensor<T>& dropped = head_dropout_.forward(*sequence, pass);
  poses_ = head_.forward(dropped.reshaped({batch * steps, lstm_.output_size()}), pass).reshaped({batch, steps, kPoseSize});
  return poses_;
}

template <typename T>
void MagicVO<T>::backward(Tensor<T>& dpose, Tensor<T>* dx) {
  if (batch_ == 0) fail("MagicVO: backward called before forward");
  if (dx) fail("MagicVO: the frames get no gradient (dx must be null)");
  if (dpose.numel() != batch_ * steps_ * kPoseSize)
    fail("MagicVO: pose gradient {} does not match the poses ({}, {}, 6)", shape_string(dpose.shape()), batch_, steps_);
  Tensor<T> dhead = dpose.reshaped({batch_ * steps_, kPoseSize});
  {
    ProfiledStage stage(*context_, "head backward");
    Tensor<T> dhead_input = dlstm_.reshaped({batch_ * steps_, lstm_.output_size()});
    head_.backward(dhead, &dhead_input);
    if (ready_) ready_(head_.parameters());
    head_dropout_.backward(dlstm_, &dlstm_);  // in place
  }
  {
    ProfiledStage stage(*context_, "lstm backward");
    lstm_.backward(dlstm_, encoder_frozen_ ? nullptr : &dfeatures_);
    if (ready_) ready_(lstm_.parameters());
  }
  if (encoder_frozen_) return;
  ProfiledStage stage(*context_, "encoder backward");
  Tensor<T> dencoder = dfeatures_.reshaped(encoder_.output_shape(pairs_.shape()));
  encoder_.backward(dencoder, nullptr);
}

template <typename T>
void pose_loss_terms(const Tensor<T>& pose, const Tensor<T>& target, double rotation_weight, Tensor<T>& dpose,
                     Tensor<T>& terms, size_t mean_pairs) {
  if (pose.numel() % kPoseSize != 0 || target.numel() != pose.numel() || dpose.numel() != pose.numel())
    fail("pose loss: pose {}, target {} and gradient {} must be equal multiples of 6", shape_string(pose.shape()),
         shape_string(target.shape()), shape_string(dpose.shape()));
  const size_t pairs = pose.numel() / kPoseSize;
  if (terms.numel() != pairs) fail("pose loss: {} terms for {} pairs", terms.numel(), pairs);
  Context& context = pose.context();
  if (mean_pairs == 0) mean_pairs = pairs;
  if (mean_pairs < pairs) fail("pose loss: a mean over {} pairs of which this process holds {}", mean_pairs, pairs);
  launch(context, context.kernel("model", "pose_loss", precision_options<T>()), cl::NDRange(pairs), as_int(pairs),
         as_int(mean_pairs), T(rotation_weight), pose, target, terms, dpose);
}

template <typename T>
double pose_loss_from_terms(const std::vector<T>& terms) {
  double sum = 0;
  for (T term : terms) sum += double(term);
  return sum / double(terms.size());
}

template <typename T>
double pose_loss(const Tensor<T>& pose, const Tensor<T>& target, double rotation_weight, Tensor<T>& dpose) {
  Tensor<T> terms(pose.context(), {pose.numel() / kPoseSize});
  pose_loss_terms(pose, target, rotation_weight, dpose, terms);
  return pose_loss_from_terms(terms.download());
}

template class MagicVO<float>;
template class MagicVO<double>;
template void pose_loss_terms<float>(const Tensor<float>&, const Tensor<float>&, double, Tensor<float>&, Tensor<float>&,
                                     size_t);
template void pose_loss_terms<double>(const Tensor<double>&, const Tensor<double>&, double, Tensor<double>&,
                                      Tensor<double>&, size_t);
template double pose_loss_from_terms<float>(const std::vector<float>&);
template double pose_loss_from_terms<double>(const std::vector<double>&);
template double pose_loss<float>(const Tensor<float>&, const Tensor<float>&, double, Tensor<float>&);
template double pose_loss<double>(const Tensor<double>&, const Tensor<double>&, double, Tensor<double>&);

}  // namespace magicvo
