#include "trainers/torch_baseline.hpp"

#include <fmt/format.h>

namespace magicvo {

std::string torch_magicvo_arguments(const ModelConfig& m, const TorchStep& s) {
  return fmt::format(
      "--batch {} --steps {} --frame-channels {} --height {} --width {} --encoder-width {} --conv6_1 {} "
      "--final-activation {} --hidden {} --layers {} --head-hidden {} --lstm-dropout {} --head-dropout {} "
      "--rotation-weight {} --lr {} --max-norm {} --clip-scope {} --optimizer {}",
      s.batch, s.steps, m.frame_channels, m.input_height, m.input_width, m.encoder.width_multiplier,
      int(m.encoder.conv6_1), int(m.encoder.final_activation), m.lstm_hidden, m.lstm_layers, m.head_hidden,
      m.lstm_dropout, m.head_dropout, s.rotation_weight, s.learning_rate, s.max_norm, name_of(s.clip_scope),
      name_of(s.optimizer));
}

}  // namespace magicvo
