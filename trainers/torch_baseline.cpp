#include "trainers/torch_baseline.hpp"

#include <fmt/format.h>

#include <fstream>

#include "core/error.hpp"

namespace magicvo {

std::string torch_magicvo_arguments(const Config& config, size_t batch, size_t steps, const std::string& yaml_path) {
  {
    std::ofstream file(yaml_path, std::ios::trunc);
    file << config_to_yaml(config);
    if (!file) fail("{}: cannot write the configuration for scripts/torch_magicvo.py", yaml_path);
  }
  return fmt::format("--config {} --batch {} --steps {}", yaml_path, batch, steps);
}

}  // namespace magicvo
