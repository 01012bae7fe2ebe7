// `magicvo bench ...`: speed measurements. Figures that are compared are taken side by side in one
// run (the machines are shared and noisy) and printed with their ratio.
// Here the subcommands and their options are registered; each benchmark is in trainers/cli/bench/.
#include <memory>
#include <string>

#include "trainers/cli/bench/benchmarks.hpp"
#include "trainers/cli/commands.hpp"

namespace magicvo::cli {

void add_bench_command(CLI::App& app) {
  auto* bench = app.add_subcommand("bench", "Measure speed (side by side, with ratios)");
  bench->require_subcommand(1);
  auto* gemm_command =
      bench->add_subcommand("gemm", "CLBlast SGEMM on the model's shapes: database, pinned and (after `tune`) tuned parameters");
  struct Options {
    std::string device;
    int repeats = 3;
  };
  auto options = std::make_shared<Options>();
  add_device_option(*gemm_command, options->device);
  gemm_command->add_option("--repeats", options->repeats, "timed runs per figure (the best is kept)")
      ->check(positive());
  gemm_command->callback([options] { bench_gemm(options->device, options->repeats); });

  auto* encoder_command = bench->add_subcommand("encoder", "FlowNetS encoder forward and backward, per layer");
  auto encoder_options = std::make_shared<EncoderBenchOptions>();
  add_device_option(*encoder_command, encoder_options->device);
  encoder_command->add_option("--repeats", encoder_options->repeats, "timed runs per figure")->check(positive());
  encoder_command->add_option("--batch", encoder_options->batch, "frame pairs per pass")->check(positive());
  encoder_command->add_option("--height", encoder_options->height, "input height")->check(positive());
  encoder_command->add_option("--width", encoder_options->width, "input width")->check(positive());
  encoder_command->add_option("--width-multiplier", encoder_options->width_multiplier, "channel multiplier")
      ->check(positive());
  encoder_command->callback([encoder_options] { bench_encoder(*encoder_options); });

  auto* lstm_command = bench->add_subcommand("lstm", "Bi-LSTM forward and backward at the paper's size");
  auto lstm_options = std::make_shared<LstmBenchOptions>();
  add_device_option(*lstm_command, lstm_options->device);
  lstm_command->add_option("--repeats", lstm_options->repeats, "timed runs per figure")->check(positive());
  lstm_command->add_option("--input", lstm_options->input, "input features (30720 = 1024x3x10)")
      ->check(positive());
  lstm_command->add_option("--hidden", lstm_options->hidden, "units per direction")->check(positive());
  lstm_command->add_option("--layers", lstm_options->layers, "stacked layers")->check(positive());
  lstm_command->add_option("--steps", lstm_options->steps, "sequence length T")->check(positive());
  lstm_command->add_option("--batch", lstm_options->batches, "batch sizes to measure")->delimiter(',')->check(positive());
  lstm_command->callback([lstm_options] { bench_lstm(*lstm_options); });

  auto* step_command = bench->add_subcommand("step", "One full training step, beside PyTorch's time for it");
  auto step_options = std::make_shared<StepBenchOptions>();
  add_device_option(*step_command, step_options->device);
  step_command->add_option("--config,-c", step_options->config, "model configuration")
      ->capture_default_str()
      ->check(CLI::ExistingFile);
  step_command->add_option("--batch", step_options->batch, "windows per step")->check(positive());
  step_command->add_option("--steps", step_options->steps, "frame pairs per window (T)")->check(positive());
  step_command->add_option("--repeats", step_options->repeats, "timed runs")->check(positive());
  step_command->add_option("--rounds", step_options->rounds,
                           "ours then PyTorch's, this many times in turn (each side's best counts; above 1 this "
                           "model stays in memory while PyTorch runs)")
      ->check(CLI::Range(1, 100));
  step_command->add_option("--torch-script", step_options->torch_script, "the PyTorch baseline")->capture_default_str();
  step_command->add_flag("--no-torch", step_options->skip_torch, "do not run the PyTorch baseline");
  step_command->add_flag("--json", step_options->json, "print one JSON object instead of the table");
  step_command->callback([step_options] { bench_step(*step_options); });

  auto* predict_command = bench->add_subcommand(
      "predict", "Inference: frame pairs per second (eval mode), beside PyTorch's eval-mode forward");
  auto predict_options = std::make_shared<PredictBenchOptions>();
  add_device_option(*predict_command, predict_options->device);
  predict_command->add_option("--config,-c", predict_options->config, "model configuration")
      ->capture_default_str()
      ->check(CLI::ExistingFile);
  predict_command->add_option("--window", predict_options->window, "pairs per pass (default: train.inference_window, else data.steps)")
      ->check(positive());
  predict_command->add_option("--batch", predict_options->batch, "windows per pass (default: train.inference_batch, else data.batch)")
      ->check(positive());
  predict_command->add_option("--pairs", predict_options->pairs, "pairs of the sequence predict runs over (default: four passes')")
      ->check(positive());
  predict_command->add_option("--repeats", predict_options->repeats, "timed runs (the best is kept)")->check(positive());
  predict_command->add_option("--torch-script", predict_options->torch_script, "the PyTorch baseline")->capture_default_str();
  predict_command->add_flag("--no-torch", predict_options->skip_torch, "do not run the PyTorch baseline");
  predict_command->add_flag("--json", predict_options->json, "print one JSON object instead of the lines");
  predict_command->callback([predict_options] { bench_predict(*predict_options); });

  auto* ranks_command = bench->add_subcommand(
      "ranks", "A data-parallel step (run with mpirun -np N): time, communication share, the overlap's gain");
  auto ranks_options = std::make_shared<RanksBenchOptions>();
  add_device_option(*ranks_command, ranks_options->device);
  ranks_command->add_option("--config,-c", ranks_options->config, "configuration")
      ->capture_default_str()
      ->check(CLI::ExistingFile);
  ranks_command->add_option("--batch", ranks_options->batch, "global batch (default: data.batch)");
  ranks_command->add_option("--steps", ranks_options->steps, "frame pairs per window (default: data.steps)");
  ranks_command->add_option("--bucket-mb", ranks_options->bucket_mb, "gradients per exchange (default: distributed.bucket_mb)")
      ->check(positive());
  ranks_command->add_option("--repeats", ranks_options->repeats, "timed steps per mode")->check(positive());
  ranks_command->add_flag("--json", ranks_options->json, "print one JSON object instead of the table");
  ranks_command->callback([ranks_options] { bench_ranks(*ranks_options); });

  auto* memory_command = bench->add_subcommand("memory", "Memory bandwidth: the host's limit beside the step's streaming passes");
  auto memory_options = std::make_shared<MemoryBenchOptions>();
  add_device_option(*memory_command, memory_options->device);
  memory_command->add_option("--megabytes", memory_options->megabytes, "array size in MiB")->check(CLI::Range(1, 16384));
  memory_command->add_option("--repeats", memory_options->repeats, "timed runs")->check(positive());
  memory_command->callback([memory_options] { bench_memory(*memory_options); });

  auto* data_command = bench->add_subcommand("data", "The data loader: preparation time and the wait with prefetching");
  auto data_options = std::make_shared<DataBenchOptions>();
  data_command->add_option("--config,-c", data_options->config, "configuration (its data section)")
      ->required()
      ->check(CLI::ExistingFile);
  data_command->add_option("--data", data_options->data, "dataset folder (default: the config's data.root)");
  data_command->add_option("--batches", data_options->batches, "batches to time")->check(CLI::Range(2, 100000));
  data_command->callback([data_options] { bench_data(*data_options); });
}

}  // namespace magicvo::cli
