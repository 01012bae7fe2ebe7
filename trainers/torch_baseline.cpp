#include "trainers/torch_baseline.hpp"

#include <fmt/format.h>

#include <fstream>

#include "core/error.hpp"
#include "io/output_file.hpp"

namespace magicvo {

std::string torch_magicvo_arguments(const Config& config, size_t batch, size_t steps, const std::string& yaml_path) {
  write_file(yaml_path, config_to_yaml(config), "configuration for scripts/torch_magicvo.py", false);
  return fmt::format("--config {} --batch {} --steps {}", yaml_path, batch, steps);
}

}  // namespace magicvo
