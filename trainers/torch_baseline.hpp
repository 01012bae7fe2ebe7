#pragma once
// The command-line arguments with which scripts/torch_magicvo.py builds the same model and step as
// this library: shared by the PyTorch parity test and `magicvo bench step`.
#include <string>

#include "model/magicvo.hpp"
#include "model/training_step.hpp"

namespace magicvo {

struct TorchStep {
  size_t batch = 1, steps = 6;
  double rotation_weight = 100, learning_rate = 1e-3, max_norm = 1.0;
  ClipScope clip_scope = ClipScope::kLstm;
  OptimizerType optimizer = OptimizerType::kAdagrad;  // bench: the update PyTorch times (parity always takes Adagrad's)
};

// "--batch B --steps T --frame-channels ... --clip-scope S" for `model` and `step`.
std::string torch_magicvo_arguments(const ModelConfig& model, const TorchStep& step);

}  // namespace magicvo
