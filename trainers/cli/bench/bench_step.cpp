// `magicvo bench step`: one full training step, its time and the time of each of its stages,
// beside PyTorch's time for the same step.
#include <fmt/format.h>
#include <nlohmann/json.hpp>
#include <sys/resource.h>
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <filesystem>
#include <functional>
#include <limits>
#include <map>
#include <string>
#include <thread>
#include <vector>

#include "blas/gemm.hpp"
#include "trainers/config.hpp"
#include "core/error.hpp"
#include "core/process.hpp"
#include "io/input_file.hpp"
#include "trainers/training_step.hpp"
#include "optim/optimizer.hpp"
#include "trainers/torch_baseline.hpp"
#include "model/flownet_encoder.hpp"
#include "trainers/cli/bench/benchmarks.hpp"
#include "trainers/cli/synthetic_step.hpp"
#include "trainers/cli/timing.hpp"

namespace magicvo::cli {

namespace {

// The work of each stage of one training step, for its rate: FLOPs (multiply-adds count two) for
// the layers, bytes moved for the streaming passes.
struct StageWork {
  double flops = 0, bytes = 0;
  double gemm_flops_per_second = 0;  // the stage's GEMMs alone, where measured (the encoder's)
};

template <typename T>
std::map<std::string, StageWork> stage_work(MagicVO<T>& model, const Config& config, size_t batch, size_t steps) {
  const ModelConfig& m = config.model;
  std::map<std::string, StageWork> work;
  Shape shape = {batch * steps, 2 * m.frame_channels, m.input_height, m.input_width};
  FlowNetEncoder<T>& encoder = model.encoder();
  for (size_t i = 0; i < encoder.layer_count(); ++i) {
    Conv2d<T>& layer = encoder.layer(i);
    const Shape out = layer.output_shape(shape);
    const double forward = 2.0 * element_count(out) * layer.shape().col_rows();
    work["encoder forward"].flops += forward;
    work["encoder backward"].flops += forward * (i == 0 ? 1 : 2);  // conv1 has no input gradient
    shape = out;
  }
  const double h = m.lstm_hidden, rows = double(batch * steps);
  for (size_t l = 0; l < m.lstm_layers; ++l) {
    const double in = l == 0 ? model.feature_size() : 2 * h;
    const double forward = 2 * 2.0 * 4 * h * (rows * in + double(batch * (steps - 1)) * h);
    work["lstm forward"].flops += forward;
    work["lstm backward"].flops += 2 * forward;
  }
  const double head = 2.0 * rows * (2 * h * m.head_hidden + m.head_hidden * 6);
  work["head forward"].flops = head;
  work["head backward"].flops = 2 * head;
  double parameters = 0;
  for (auto* p : model.parameters()) parameters += double(p->value.numel());
  const double arrays = config.optimizer.type == OptimizerType::kAdam ? 7 : config.optimizer.type == OptimizerType::kAdagrad ? 5
                        : config.optimizer.momentum != 0 ? 5 : 3;  // read and written per element
  work["zero gradients"].bytes = sizeof(T) * parameters;
  work["gradient norms"].bytes = sizeof(T) * parameters;
  work["optimizer"].bytes = arrays * sizeof(T) * parameters;  // the clipping coefficient applied on the way
  return work;
}

// The rate of the encoder's GEMMs alone, forward and backward, on the configured backend (on a CPU
// device the host BLAS, called as the library calls it), timed in this run: per layer the columns
// algorithm's products (forward W x col; backward dW += dz x col^T and, but for conv1,
// dcol = W^T x dz) over as many images as its workspace takes at once, best of `repeats` each,
// weighted by the chunks the batch needs. Layers on the direct path are counted as the GEMMs their
// shapes would run. It is the limit the encoder's stages are measured against: what they spend
// beyond it is im2col, col2im, the layout swaps, the activations (or a direct kernel's distance).
template <typename T>
void measure_encoder_gemms(Context& context, MagicVO<T>& model, const Config& config, size_t batch, size_t steps,
                           int repeats, std::map<std::string, StageWork>& work) {
  const ModelConfig& m = config.model;
  Shape shape = {batch * steps, 2 * m.frame_channels, m.input_height, m.input_width};
  FlowNetEncoder<T>& encoder = model.encoder();
  double flops[2] = {0, 0}, seconds[2] = {0, 0};
  for (size_t i = 0; i < encoder.layer_count(); ++i) {
    Conv2d<T>& layer = encoder.layer(i);
    const Shape out = layer.output_shape(shape);
    const size_t channels = out[1], rows = layer.shape().col_rows(), area = out[2] * out[3];
    const size_t images = std::clamp<size_t>(layer.workspace_limit() / ((rows + channels) * area), 1, out[0]);
    const size_t columns = images * area;
    const double chunks = double(out[0]) / double(images);
    Tensor<T> weight(context, {channels, rows}), col(context, {rows, columns}), product(context, {channels, columns});
    weight.fill(T(0.01)), col.fill(T(0.5)), product.fill(T(0.25));
    const double whole_batch = 2.0 * double(channels) * double(rows) * double(out[0] * area);
    seconds[0] += chunks * best_time(context, repeats, [&] {
      gemm<T>(Transpose::kNo, Transpose::kNo, channels, columns, rows, T(1), weight, rows, col, columns, T(0), product,
              columns);
    });
    flops[0] += whole_batch;
    seconds[1] += chunks * best_time(context, repeats, [&] {
      gemm<T>(Transpose::kNo, Transpose::kYes, channels, rows, columns, T(1), product, columns, col, columns, T(1),
              weight, rows);
    });
    flops[1] += whole_batch;
    if (i > 0) {
      seconds[1] += chunks * best_time(context, repeats, [&] {
        gemm<T>(Transpose::kYes, Transpose::kNo, rows, columns, channels, T(1), weight, rows, product, columns, T(0), col,
                columns);
      });
      flops[1] += whole_batch;
    }
    shape = out;
  }
  work["encoder forward"].gemm_flops_per_second = flops[0] / seconds[0];
  work["encoder backward"].gemm_flops_per_second = flops[1] / seconds[1];
}

double peak_rss_mib(int who) {
  rusage usage{};
  getrusage(who, &usage);
  return double(usage.ru_maxrss) / 1024.0;  // Linux reports KiB
}

// The step's best time over the repeats (and the rounds), each round's, and the stages of its
// fastest profiled run.
struct StepMeasurement {
  double seconds = std::numeric_limits<double>::infinity(), profiled = std::numeric_limits<double>::infinity();
  std::vector<double> round_seconds;
  double peak_rss_mib = 0;  // after the steps, before the GEMMs alone add their operands
  std::vector<StageProfile::Stage> stages;
  std::map<std::string, StageWork> work;
};

// With --rounds R > 1, `between_rounds(r)` runs after round r's steps (PyTorch's turn), this
// model still in memory; with one round PyTorch runs after this returns, the memory released.
StepMeasurement measure_step(const StepBenchOptions& o, const Config& config, nlohmann::json& report,
                             const std::function<void(int)>& between_rounds) {
  StepMeasurement measured;
  const ModelConfig& m = config.model;
  SyntheticStep synthetic(o.device, config, GemmChoice::kConfigured, o.batch, o.steps);
  Context& context = synthetic.context;
  MagicVO<float>& model = synthetic.model;
  report["device"] = context.info().name;
  report["gemm_backend"] = name_of(gemm_backend(context));
  report["config"] = o.config;
  report["batch"] = o.batch;
  report["steps"] = o.steps;
  report["parameters"] = model.parameter_count();
  if (!o.json)
    fmt::print("device: {}; GEMM: {}\nconfig {}: {}x{} frames, encoder x{}, Bi-LSTM {}x{}, {} parameters; "
               "B={} T={}; {} {}\n",
               context.info().name, gemm_description(context), o.config, m.input_height,
               m.input_width, m.encoder.width_multiplier, m.lstm_layers, m.lstm_hidden, model.parameter_count(),
               o.batch, o.steps, name_of(config.optimizer.type),
               config.clip.max_norm > 0 ? std::string("+ clip ") + name_of(config.clip.scope) : "");
  auto step = [&] { synthetic.run(); };
  for (int round = 0; round < o.rounds; ++round) {
    measured.round_seconds.push_back(best_time(context, o.repeats, step));
    measured.seconds = std::min(measured.seconds, measured.round_seconds.back());
    if (o.rounds > 1) between_rounds(round);
  }
  context.profile().set_enabled(true);
  for (int r = 0; r < o.repeats; ++r) {  // the fastest profiled step's stages
    context.profile().clear();
    const auto start = std::chrono::steady_clock::now();
    step();
    context.finish();
    const double total = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
    if (total < measured.profiled) {
      measured.profiled = total;
      measured.stages = context.profile().stages();
    }
  }
  context.profile().set_enabled(false);
  measured.work = stage_work(model, config, o.batch, o.steps);
  measured.peak_rss_mib = peak_rss_mib(RUSAGE_SELF);
  measure_encoder_gemms(context, model, config, o.batch, o.steps, o.repeats, measured.work);
  return measured;  // with one round, the device memory is released before PyTorch runs
}

void report_step(const StepBenchOptions& o, const StepMeasurement& m, nlohmann::json& report) {
  const double pairs = double(o.batch * o.steps);
  report["step_seconds"] = m.seconds;
  report["seconds_per_pair"] = m.seconds / pairs;
  report["peak_rss_mib"] = m.peak_rss_mib;
  report["profiled_step_seconds"] = m.profiled;
  nlohmann::json stage_rows = nlohmann::json::array();
  if (!o.json) {
    fmt::print("magicvo-cl: step {:.3f} s, {:.4f} s per pair, peak resident memory {:.0f} MiB\n", m.seconds, m.seconds / pairs,
               m.peak_rss_mib);
    fmt::print("per stage (a profiled step: each stage waits for the device at both ends; 'read back' is the step's "
               "one blocking read)\n{:<24} {:>10} {:>7} {:>12}\n", "stage", "ms", "share", "rate");
  }
  double staged = 0;
  for (const auto& stage : m.stages) {
    staged += stage.seconds;
    const StageWork w = m.work.count(stage.name) ? m.work.at(stage.name) : StageWork{};
    nlohmann::json row = {{"stage", stage.name}, {"seconds", stage.seconds}, {"share", stage.seconds / m.profiled}};
    std::string rate;
    if (w.flops > 0) {
      row["gflops"] = w.flops / stage.seconds / 1e9;
      rate = fmt::format("{:.1f} GFLOP/s", w.flops / stage.seconds / 1e9);
      if (w.gemm_flops_per_second > 0) {
        const double of_gemm = w.flops / stage.seconds / w.gemm_flops_per_second;
        row["gemm_alone_gflops"] = w.gemm_flops_per_second / 1e9;
        row["of_gemm_alone"] = of_gemm;
        rate += fmt::format(", {:.0f}% of its GEMMs alone ({:.1f})", 100 * of_gemm, w.gemm_flops_per_second / 1e9);
      }
    } else if (w.bytes > 0) {
      row["gbytes_per_second"] = w.bytes / stage.seconds / 1e9;
      rate = fmt::format("{:.1f} GB/s", w.bytes / stage.seconds / 1e9);
    }
    stage_rows.push_back(row);
    if (!o.json)
      fmt::print("{:<24} {:>10.2f} {:>6.1f}% {:>12}\n", stage.name, stage.seconds * 1e3, 100 * stage.seconds / m.profiled,
                 rate);
  }
  report["stages"] = stage_rows;
  report["host_outside_stages_seconds"] = m.profiled - staged;
  if (!o.json)
    fmt::print("{:<24} {:>10.2f} {:>6.1f}%\n{:<24} {:>10.2f}\n", "host, between stages", (m.profiled - staged) * 1e3,
               100 * (m.profiled - staged) / m.profiled, "profiled step", m.profiled * 1e3);
}

// PyTorch's rounds of the same step: each round's best step, and why not when one could not run.
struct TorchRounds {
  std::vector<double> seconds;
  double peak_rss_mib = 0;
  std::string output, why_not;  // the fastest round's output (else the failed one's)

  void run(const StepBenchOptions& o, const Config& config) {
    if (!why_not.empty()) return;  // a round that failed ends them
    const TorchBenchmark round = run_torch_benchmark(o.torch_script, "bench", config, o.batch, o.steps, o.repeats);
    const std::optional<double> theirs = round.number_after("step ");
    if (!round.why_not.empty()) {
      why_not = round.why_not, output = round.output;
    } else if (!theirs) {
      why_not = "the script failed (no step time in its output)", output = round.output;
    } else {
      if (seconds.empty() || *theirs < *std::min_element(seconds.begin(), seconds.end())) output = round.output;
      seconds.push_back(*theirs);
      // The script reports its own peak (its VmHWM): the children's getrusage peak would count
      // the pages the child shared with this process between fork and exec.
      peak_rss_mib = std::max(peak_rss_mib, round.number_after("peak resident ").value_or(0.0));
    }
    if (!why_not.empty() && !o.json)
      fmt::print("pytorch: not measured ({}){}\n", why_not, output.empty() ? "" : ": " + output);
  }
};

// PyTorch's best step beside ours, into the report; empty when measured, else why not.
std::string report_torch_step(const StepBenchOptions& o, const StepMeasurement& ours, const TorchRounds& theirs,
                              nlohmann::json& report) {
  if (!theirs.why_not.empty()) return theirs.why_not;
  const double pairs = double(o.batch * o.steps);
  const double best = *std::min_element(theirs.seconds.begin(), theirs.seconds.end());
  report["pytorch"] = {{"measured", true},
                       {"step_seconds", best},
                       {"seconds_per_pair", best / pairs},
                       {"peak_rss_mib", theirs.peak_rss_mib},
                       {"output", theirs.output}};
  report["ratio"] = ours.seconds / best;
  nlohmann::json rounds = nlohmann::json::array();
  for (size_t r = 0; r < theirs.seconds.size(); ++r)
    rounds.push_back({{"magicvo_cl_seconds", ours.round_seconds[r]},
                      {"pytorch_seconds", theirs.seconds[r]},
                      {"ratio", ours.round_seconds[r] / theirs.seconds[r]}});
  report["rounds"] = rounds;
  if (!o.json) {
    fmt::print("pytorch (same step, same machine, this run{}): {}", o.rounds > 1 ? ", its best round" : "",
               theirs.output);
    if (o.rounds > 1) {
      std::string each;
      for (const auto& round : rounds) each += fmt::format(" {:.2f}", round["ratio"].get<double>());
      fmt::print("rounds, ours then PyTorch's, {} times: best step {:.3f} s against {:.3f} s; each round's ratio:{}\n",
                 o.rounds, ours.seconds, best, each);
    }
    fmt::print("ratio magicvo-cl / pytorch: {:.2f} (above 1: slower than PyTorch)\n", ours.seconds / best);
  }
  return "";
}

}  // namespace

// One full training step (forward, loss, backward, clipping, the optimizer) of the configured
// model, next to PyTorch's time for the same step measured in the same run by
// scripts/torch_magicvo.py (when python3-torch is installed). Then the same step once more with
// the per-stage profile on (runtime/profile.hpp), whose stages wait for the device at each end.
void bench_step(const StepBenchOptions& o) {
  const Config config = load_config(o.config);
  if (!o.skip_torch) check_regular_input(o.torch_script, "--torch-script");  // before the minutes of our own step
  nlohmann::json report;
  TorchRounds torch;
  const StepMeasurement measured =
      measure_step(o, config, report, [&](int) { if (!o.skip_torch) torch.run(o, config); });
  report_step(o, measured, report);
  if (!o.skip_torch && o.rounds == 1) torch.run(o, config);
  const std::string why = o.skip_torch ? "--no-torch" : report_torch_step(o, measured, torch, report);
  if (!why.empty()) report["pytorch"] = {{"measured", false}, {"why", why}, {"output", torch.output}};
  if (o.json) fmt::print("{}\n", report.dump(2));
  // A baseline that ran and failed is an error (a missing PyTorch is said above, and is not).
  if (why.rfind("the script failed", 0) == 0)
    fail("bench step: PyTorch's baseline {}: {} (its output is above, or under --json in pytorch.output; --no-torch skips it)", why,
         o.torch_script);
}

}  // namespace magicvo::cli
