#pragma once
// The benchmarks of `magicvo bench`, one file each in trainers/cli/bench/: their options and entry
// points, which trainers/cli/cmd_bench.cpp registers as subcommands.
#include <cstddef>
#include <string>
#include <vector>

#include "trainers/cli/shipped_files.hpp"

namespace magicvo::cli {

void bench_gemm(const std::string& device_spec, int repeats);

struct EncoderBenchOptions {
  std::string device;
  int repeats = 2;
  size_t batch = 1, height = 192, width = 640;
  double width_multiplier = 1.0;
};

void bench_encoder(const EncoderBenchOptions& o);

struct LstmBenchOptions {
  std::string device;
  int repeats = 2;
  size_t input = 30720, hidden = 1000, layers = 2, steps = 6;
  std::vector<size_t> batches = {1, 4};
};

void bench_lstm(const LstmBenchOptions& o);

struct StepBenchOptions {
  std::string device, config = shipped_file("configs/paper.yaml");
  std::string torch_script = shipped_file("scripts/torch_magicvo.py");
  size_t batch = 1, steps = 6;
  int repeats = 2;
  int rounds = 1;  // ours then PyTorch's, alternately; each side's best over the rounds
  bool skip_torch = false, json = false;
};

void bench_step(const StepBenchOptions& o);

struct PredictBenchOptions {
  std::string device, config = shipped_file("configs/paper.yaml");
  std::string torch_script = shipped_file("scripts/torch_magicvo.py");
  size_t window = 0, batch = 0, pairs = 0;  // 0: the config's inference window and batch; four passes' pairs
  int repeats = 3;
  bool skip_torch = false, json = false;
};

void bench_predict(const PredictBenchOptions& o);

struct MemoryBenchOptions {
  std::string device;
  size_t megabytes = 512;
  int repeats = 3;
};

void bench_memory(const MemoryBenchOptions& o);

struct DataBenchOptions {
  std::string config, data;
  size_t batches = 20;
};

void bench_data(const DataBenchOptions& o);

struct RanksBenchOptions {
  std::string device, config = shipped_file("configs/demo.yaml");
  size_t batch = 0, steps = 0;  // 0: the config's data.batch and data.steps
  double bucket_mb = 0;         // 0: the config's distributed.bucket_mb
  int repeats = 5;
  bool json = false;
};

void bench_ranks(const RanksBenchOptions& o);

}  // namespace magicvo::cli
