#pragma once
// How scripts/torch_magicvo.py builds the same model and step as this library: shared by the
// PyTorch parity test and the benchmarks beside PyTorch (`bench step`, `bench predict`). The script
// reads the configuration itself (PyYAML), so the model, the loss, the clipping and the optimizer
// are spelt in one file.
#include <optional>
#include <string>

#include "trainers/config.hpp"

namespace magicvo {

// Writes `config` with every key (config_to_yaml) to `yaml_path` and returns the script's
// arguments: "--config PATH --batch B --steps T".
std::string torch_magicvo_arguments(const Config& config, size_t batch, size_t steps, const std::string& yaml_path);

// One run of the script's benchmark `mode` ("bench", "bench-predict") on this machine's hardware
// threads, the configuration in a temporary file. `why_not` is set when it could not run
// (python3-torch missing) or failed (then `output` says how).
struct TorchBenchmark {
  std::string output, why_not;
  // The number that follows the last `label` in the output ("step " -> seconds): the summary line
  // comes last, after any warning; none when absent.
  std::optional<double> number_after(const std::string& label) const;
};
TorchBenchmark run_torch_benchmark(const std::string& script, const std::string& mode, const Config& config,
                                   size_t batch, size_t steps, int repeats);

}  // namespace magicvo
