#pragma once
// MagicVO (paper, section 3): frame pairs stacked into 2C channels -> FlowNetS encoder -> flattened
// features (B, T, F) -> Bi-LSTM -> dropout -> pose head -> (B, T, 6) relative poses
// (translation, then Euler angles). Parameter names are those of the PyTorch module the project's
// scripts build (conv1.0.weight ..., lstm.weight_ih_l0 ..., fc.0.weight ...), in that order.
#include <array>
#include <memory>
#include <string>
#include <vector>

#include "layers/dropout.hpp"
#include "layers/lstm.hpp"
#include "model/flownet_encoder.hpp"
#include "model/pose_head.hpp"
#include "optim/grad_clip.hpp"

namespace magicvo {

struct ModelConfig {
  size_t frame_channels = 3;  // RGB: datasets/preprocess.hpp's kFrameChannels, the only value the data offers
  size_t input_height = 192, input_width = 640;
  EncoderConfig encoder;      // input_channels is set to 2 * frame_channels
  size_t lstm_hidden = 1000, lstm_layers = 2;
  bool lstm_bidirectional = true;  // DeepVO's is unidirectional
  double lstm_dropout = 0.5;  // between the LSTM layers
  double head_dropout = 0.5;  // on the Bi-LSTM's output, before the head
  size_t head_hidden = 128;  // 0: one linear layer to the pose (DeepVO's head)
  // The head predicts standardised motion (see PoseHead); the statistics come from the training
  // split's relative poses and travel in checkpoints.
  bool standardize_pose = false;
};

// "DeepVO" for its layout (a batch-norm encoder, a unidirectional LSTM, one linear layer), else
// "MagicVO": the name tables and plots give the model.
inline std::string architecture_name(const ModelConfig& config) {
  return config.encoder.batch_norm && !config.lstm_bidirectional && config.head_hidden == 0 ? "DeepVO" : "MagicVO";
}

// One of a model's constants (MagicVO::constants): a name and its values, in double.
struct ModelConstant {
  std::string name;
  std::vector<double> values;
};

template <typename T>
class MagicVO final : public Module<T> {
 public:
  MagicVO(Context& context, const ModelConfig& config);

  const ModelConfig& config() const { return config_; }
  Context& context() { return *context_; }
  size_t feature_size() const { return feature_size_; }
  FlowNetEncoder<T>& encoder() { return encoder_; }
  Lstm<T>& lstm() { return lstm_; }
  PoseHead<T>& head() { return head_; }
  void append_state(std::vector<StateTensor<T>>& state) override;
  size_t parameter_count();
  // PyTorch-like defaults (see each layer), drawn from one generator seeded with `seed`, in
  // parameter order.
  void init_default(uint64_t seed);
  void init_default(HostRandom& random) override;
  void zero_grad();
  // The input normalisation the model's frames are made with, per channel: (x - mean) / std, which
  // the loaders apply on the host (datasets/preprocess). The identity (0, 1) until set; every std
  // must be positive and every value finite.
  using ChannelArray = std::array<double, 3>;
  void set_input_normalization(const ChannelArray& mean, const ChannelArray& std);
  const ChannelArray& input_mean() const { return input_mean_; }
  const ChannelArray& input_std() const { return input_std_; }

  // The model's constants beside its parameters and buffers, under the PyTorch export's names:
  // input_mean, input_std (3 each) and the head's pose_mean, pose_std (6 each). Kept in double,
  // as computed, so that a saved model normalises with exactly the values it trained with
  // (checkpoints write them as /model/<name>, in double).
  std::vector<ModelConstant> constants() const;
  // Sets the constants by name: each of constants() once, of its size.
  void set_constants(const std::vector<ModelConstant>& constants);

  // A frozen encoder keeps its weights and statistics: it runs in evaluation mode, and backward
  // stops at its output (and saves its cost).
  void set_encoder_frozen(bool frozen) { encoder_frozen_ = frozen; }

  Shape output_shape(const Shape& frames) const override;  // (B, T+1, C, H, W) -> (B, T, 6)
  const Tensor<T>& forward(const Tensor<T>& frames, const Pass& pass) override;
  // The pairs and the gradients between the parts, and the parts' own; a frozen encoder runs as
  // in evaluation.
  size_t planned_elements(const Shape& frames, bool training) const override;
  // From d loss / d pose: adds every parameter's gradient. The frames get none: dx must be null.
  void backward(Tensor<T>& dpose, Tensor<T>* dx = nullptr) override;
  void append_activation_signs(std::vector<uint8_t>& signs) const override;
  // Told module by module (the head, the Bi-LSTM, the encoder's layers from the last) as their
  // gradients are enqueued, for data-parallel training's exchange.
  void set_gradients_ready(GradientsReady<T> ready);

 private:
  Context* context_;
  ModelConfig config_;
  FlowNetEncoder<T> encoder_;
  size_t feature_size_;
  Lstm<T> lstm_;
  Dropout<T> head_dropout_;
  PoseHead<T> head_;
  size_t batch_ = 0, steps_ = 0;
  bool encoder_frozen_ = false;
  GradientsReady<T> ready_;
  Tensor<T> pairs_, dfeatures_, dlstm_;
  Tensor<T> poses_;  // the head's output viewed as (B, T, 6)
  ChannelArray input_mean_{0, 0, 0}, input_std_{1, 1, 1};
};

// The loss of the paper's equation 5: mean over batch and time of |t_hat - t|^2 + w |phi_hat - phi|^2.
// Writes its gradient into dpose; the sum is taken on the host in a fixed order.
template <typename T>
double pose_loss(const Tensor<T>& pose, const Tensor<T>& target, double rotation_weight, Tensor<T>& dpose);
// The same in two halves, so a training step reads nothing back until it ends: the per-pair terms
// and dpose enqueued (terms has one element per pair), then the mean of the terms read back.
// dpose is the gradient of the mean over `mean_pairs` pairs (0: these), so that in data-parallel
// training the ranks' gradients add up to the global batch's.
template <typename T>
void pose_loss_terms(const Tensor<T>& pose, const Tensor<T>& target, double rotation_weight, Tensor<T>& dpose,
                     Tensor<T>& terms, size_t mean_pairs = 0);
template <typename T>
double pose_loss_from_terms(const std::vector<T>& terms);

extern template class MagicVO<float>;
extern template class MagicVO<double>;

}  // namespace magicvo
