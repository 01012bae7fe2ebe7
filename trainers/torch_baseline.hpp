#pragma once
// How scripts/torch_magicvo.py builds the same model and step as this library: shared by the
// PyTorch parity test and `magicvo bench step`. The script reads the configuration itself (PyYAML),
// so the model, the loss, the clipping and the optimizer are spelt in one file.
#include <string>

#include "trainers/config.hpp"

namespace magicvo {

// Writes `config` with every key (config_to_yaml) to `yaml_path` and returns the script's
// arguments: "--config PATH --batch B --steps T".
std::string torch_magicvo_arguments(const Config& config, size_t batch, size_t steps, const std::string& yaml_path);

}  // namespace magicvo
