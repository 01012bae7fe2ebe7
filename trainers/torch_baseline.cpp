#include "trainers/torch_baseline.hpp"

#include <fmt/format.h>
#include <unistd.h>

#include <algorithm>
#include <filesystem>
#include <thread>

#include "core/error.hpp"
#include "core/process.hpp"
#include "io/output_file.hpp"

namespace magicvo {

std::string torch_magicvo_arguments(const Config& config, size_t batch, size_t steps, const std::string& yaml_path) {
  write_file(yaml_path, config_to_yaml(config), "configuration for scripts/torch_magicvo.py", false);
  return fmt::format("--config {} --batch {} --steps {}", yaml_path, batch, steps);
}

std::optional<double> TorchBenchmark::number_after(const std::string& label) const {
  const size_t at = output.rfind(label);  // the summary line is the script's last
  if (at == std::string::npos) return std::nullopt;
  try {
    return std::stod(output.substr(at + label.size()));
  } catch (const std::exception&) {
    return std::nullopt;
  }
}

TorchBenchmark run_torch_benchmark(const std::string& script, const std::string& mode, const Config& config,
                                   size_t batch, size_t steps, int repeats) {
  TorchBenchmark run;
  if (run_command("/usr/bin/python3 -c 'import torch'", run.output) != 0) {
    run.output.clear();
    run.why_not = "python3-torch is not installed: apt-get install python3-torch";
    return run;
  }
  const std::string yaml_path =
      (std::filesystem::temp_directory_path() / fmt::format("magicvo-{}-{}.yaml", mode, ::getpid())).string();
  const std::string command =
      fmt::format("/usr/bin/python3 {} {} --threads {} --repeats {} {}", script, mode,
                  std::max(1u, std::thread::hardware_concurrency()), repeats,
                  torch_magicvo_arguments(config, batch, steps, yaml_path));
  const int status = run_command(command, run.output);
  std::filesystem::remove(yaml_path);
  if (status != 0) run.why_not = fmt::format("the script failed (status {})", status);
  return run;
}

}  // namespace magicvo
