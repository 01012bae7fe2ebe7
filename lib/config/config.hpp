#pragma once
// The run configuration, read from a YAML file (configs/*.yaml) with OpenCV's FileStorage, whose
// YAML files begin with the line `%YAML:1.0`. Sections: model, loss, optimizer, clip. Every key is
// optional (the defaults are the paper's); an unknown section or key, a value of the wrong type or
// out of range is an error naming the file and the key, so a typo never passes silently.
#include <string>

#include "model/magicvo.hpp"
#include "model/training_step.hpp"
#include "optim/optimizer.hpp"

namespace magicvo {

struct Config {
  ModelConfig model;
  uint64_t seed = 1;  // model.seed: parameter initialisation (and, later, shuffling and dropout)
  LossConfig loss;
  OptimizerConfig optimizer;
  ClipConfig clip;
  std::string source;  // the file's path, for messages
  std::string text;    // the file's text, stored with checkpoints
};

Config load_config(const std::string& path);
// Parses YAML text; `source` names it in messages.
Config parse_config(const std::string& text, const std::string& source);

}  // namespace magicvo
