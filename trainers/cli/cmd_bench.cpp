// `magicvo bench ...`: speed measurements. Figures that are compared are taken side by side in one
// run (the machines are shared and noisy) and printed with their ratio.
#include <fmt/format.h>
#include <nlohmann/json.hpp>
#include <sys/resource.h>
#include <unistd.h>

#include <cstdio>
#include <filesystem>
#include <cstring>
#include <limits>
#include <map>
#include <chrono>
#include <thread>

#include "blas/gemm.hpp"
#include "trainers/config.hpp"
#include "core/process.hpp"
#include "datasets/loader.hpp"
#include "layers/lstm.hpp"
#include "trainers/training_step.hpp"
#include "optim/grad_clip.hpp"
#include "optim/optimizer.hpp"
#include "core/error.hpp"
#include "dist/communicator.hpp"
#include "dist/gradient_exchange.hpp"
#include "trainers/torch_baseline.hpp"
#include "trainers/trainer.hpp"
#include "model/flownet_encoder.hpp"
#include "trainers/cli/commands.hpp"
#include "trainers/cli/synthetic_step.hpp"
#include "trainers/cli/timing.hpp"

namespace magicvo::cli {

namespace {

struct GemmBenchShape {
  const char* name;
  size_t m, n, k;
};

// The model's GEMM shapes at 6×192×640 (encoder layers as im2col products, LSTM input projection
// and recurrence), as in shared/bench/gemm_bench.cpp, plus a square reference.
const GemmBenchShape kGemmShapes[] = {
    {"conv2 fwd (128x7680x1600)", 128, 7680, 1600},  {"conv3_1 fwd (256x1920x2304)", 256, 1920, 2304},
    {"conv4_1 fwd (512x480x4608)", 512, 480, 4608},  {"square 1024", 1024, 1024, 1024},
    {"lstm-in (4000x16x30720)", 4000, 16, 30720},    {"lstm-rec (4000x2x1000)", 4000, 2, 1000},
};

void bench_gemm(const std::string& device_spec, int repeats) {
  Context context = Context::open(device_spec);
  set_gemm_backend(context, GemmBackend::kClblast);
  const GemmTuning in_force = gemm_tuning(context);
  std::vector<GemmTuning> tunings = {GemmTuning::kDatabase, GemmTuning::kPinned};
  if (in_force == GemmTuning::kTuned) tunings.push_back(GemmTuning::kTuned);  // `magicvo tune` has run here
  fmt::print("device: {}\nCLBlast GEMM, row-major C = A·B, float32; best of {} runs after a warm-up\n", context.info().name,
             repeats);
  fmt::print("{:<30} {:>16} {:>16}{} {:>8}\n", "shape (MxNxK)", "database GF/s", "pinned GF/s",
             tunings.size() > 2 ? fmt::format(" {:>16}", "tuned GF/s") : "", "ratio");
  for (const auto& shape : kGemmShapes) {
    Tensor<float> a(context, {shape.m, shape.k}), b(context, {shape.k, shape.n}), c(context, {shape.m, shape.n});
    a.fill(0.5f);
    b.fill(0.25f);
    const double flops = 2.0 * shape.m * shape.n * shape.k;
    std::vector<double> seconds;
    for (GemmTuning tuning : tunings) {
      set_gemm_tuning(context, tuning);
      seconds.push_back(best_time(context, repeats, [&] {
        gemm(Transpose::kNo, Transpose::kNo, shape.m, shape.n, shape.k, 1.0f, a, shape.k, b, shape.n, 0.0f, c, shape.n);
      }));
    }
    std::string row = fmt::format("{:<30}", shape.name);
    for (double s : seconds) row += fmt::format(" {:>16.1f}", flops / s / 1e9);
    fmt::print("{} {:>7.2f}x\n", row, seconds[0] / seconds.back());
  }
  fmt::print("ratio: database time over {} time\n", gemm_tuning_name(tunings.back()));
  set_gemm_tuning(context, in_force);
}

struct EncoderBenchOptions {
  std::string device;
  int repeats = 2;
  size_t batch = 1, height = 192, width = 640;
  double width_multiplier = 1.0;
};

// Forward and backward of every encoder layer at the given input, timed one layer at a time, and
// the whole encoder end to end. FLOPs count multiply-adds as two; backward = weight gradient plus
// input gradient (conv1 computes no input gradient: its input is the data).
void bench_encoder(const EncoderBenchOptions& o) {
  Context context = Context::open(o.device);
  EncoderConfig config;
  config.width_multiplier = o.width_multiplier;
  FlowNetEncoder<float> encoder(context, config);
  HostRandom random(1);
  encoder.init_default(random);
  fmt::print("device: {}; GEMM: {}\nFlowNetS encoder, input {}x6x{}x{}, width x{}, float32; best of {} runs\n",
             context.info().name, gemm_tuning_name(gemm_tuning(context)), o.batch, o.height, o.width,
             o.width_multiplier, o.repeats);
  fmt::print("{:<9} {:<18} {:>16} {:>10} {:>9} {:>10} {:>9}\n", "layer", "shape", "output", "fwd ms", "GF/s",
             "bwd ms", "GF/s");
  Shape shape = {o.batch, 6, o.height, o.width};
  double total_forward = 0, total_backward = 0, flops_forward = 0, flops_backward = 0;
  for (size_t i = 0; i < encoder.layer_count(); ++i) {
    Conv2d<float>& layer = encoder.layer(i);
    const Shape out = layer.output_shape(shape);
    Tensor<float> x(context, shape), dy(context, out), dx(context, shape);
    x.fill(0.5f);
    const double forward_flops = 2.0 * element_count(out) * layer.shape().col_rows();
    const double forward = best_time(context, o.repeats, [&] { layer.forward(x, Pass::evaluation()); });
    const bool input_grad = i > 0;
    const double backward = best_time(context, o.repeats, [&] {
      dy.fill(1.0f);
      layer.backward(dy, input_grad ? &dx : nullptr);
    });
    const double backward_flops = forward_flops * (input_grad ? 2 : 1);
    fmt::print("{:<9} {:<18} {:>16} {:>10.2f} {:>9.1f} {:>10.2f} {:>9.1f}\n", encoder.layer_name(i),
               layer.shape().to_string(), shape_string({out[1], out[2], out[3]}), forward * 1e3,
               forward_flops / forward / 1e9, backward * 1e3, backward_flops / backward / 1e9);
    total_forward += forward;
    total_backward += backward;
    flops_forward += forward_flops;
    flops_backward += backward_flops;
    shape = out;
  }
  fmt::print("{:<9} {:<18} {:>16} {:>10.2f} {:>9.1f} {:>10.2f} {:>9.1f}\n", "sum", "", "", total_forward * 1e3,
             flops_forward / total_forward / 1e9, total_backward * 1e3, flops_backward / total_backward / 1e9);
  Tensor<float> x(context, {o.batch, 6, o.height, o.width});
  Tensor<float> dy(context, encoder.output_shape(x.shape()));
  const double whole = best_time(context, o.repeats, [&] {
    encoder.forward(x, Pass::evaluation());
    dy.fill(1.0f);
    encoder.backward(dy, nullptr);
  });
  fmt::print("whole encoder forward+backward: {:.1f} ms ({:.1f} GF/s), {:.1f} ms per frame pair\n", whole * 1e3,
             (flops_forward + flops_backward) / whole / 1e9, whole * 1e3 / o.batch);
}

// The best time of `repeats` runs (after one that also faults the pages in) of body(begin, end)
// over 0 .. n, split into equal parts, one per hardware thread.
template <typename Body>
double best_host_time(size_t n, int repeats, Body&& body) {
  const unsigned threads = std::max(1u, std::thread::hardware_concurrency());
  double best = std::numeric_limits<double>::infinity();
  for (int r = 0; r <= repeats; ++r) {
    const auto start = std::chrono::steady_clock::now();
    std::vector<std::thread> pool;
    for (unsigned t = 0; t < threads; ++t) pool.emplace_back([&, t] { body(n * t / threads, n * (t + 1) / threads); });
    for (auto& thread : pool) thread.join();
    const double seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
    if (r > 0) best = std::min(best, seconds);
  }
  return best;
}

// The host's read bandwidth in bytes per second: a sum of squares over `bytes` of floats on every
// hardware thread (STREAM's way; on a CPU device, the limit of a streaming pass).
double host_read_bandwidth(size_t bytes, int repeats) {
  const size_t n = bytes / sizeof(float);
  std::vector<float> a(n, 1.0f);
  std::vector<float> sums(std::max(1u, std::thread::hardware_concurrency()));
  const double seconds = best_host_time(n, repeats, [&](size_t begin, size_t end) {
    float s[16] = {};
    for (size_t i = begin; i + 16 <= end; i += 16)
      for (int l = 0; l < 16; ++l) s[l] += a[i + l] * a[i + l];
    sums[begin * sums.size() / n] = s[0];  // kept, so the loop is not optimised away
  });
  return double(n * sizeof(float)) / seconds;
}

struct LstmBenchOptions {
  std::string device;
  int repeats = 2;
  size_t input = 30720, hidden = 1000, layers = 2, steps = 6;
  std::vector<size_t> batches = {1, 4};
};

// FLOPs of one LSTM direction-layer forward: input projection 2·B·T·4H·I, recurrence 2·B·(T-1)·4H·H;
// backward twice that (weight gradients and input gradients).
void bench_lstm(const LstmBenchOptions& o) {
  Context context = Context::open(o.device);
  LstmConfig config{o.input, o.hidden, o.layers, true, 0.5};
  Lstm<float> lstm(context, "lstm", config);
  HostRandom random(1);
  lstm.init_default(random);
  fmt::print("device: {}; GEMM: {}\nBi-LSTM I={} H={} layers={} T={}, dropout 0.5, float32; best of {} runs\n",
             context.info().name, gemm_tuning_name(gemm_tuning(context)), o.input, o.hidden, o.layers, o.steps,
             o.repeats);
  fmt::print("{:>3} {:>12} {:>9} {:>12} {:>9} {:>14}\n", "B", "forward ms", "GF/s", "backward ms", "GF/s",
             "ms per pair");
  double best_forward = std::numeric_limits<double>::infinity(), best_backward = best_forward;
  for (size_t batch : o.batches) {
    Tensor<float> x(context, {batch, o.steps, o.input}), dx(context, {batch, o.steps, o.input});
    Tensor<float> dy(context, {batch, o.steps, lstm.output_size()});
    x.fill(0.1f);
    dy.fill(0.01f);
    double flops = 0;
    for (size_t l = 0; l < o.layers; ++l) {
      const double in = l == 0 ? o.input : lstm.output_size();
      flops += 2 * 2.0 * batch * 4 * o.hidden * (o.steps * in + (o.steps - 1) * o.hidden);
    }
    RandomStream stream{1, 0};
    const double forward = best_time(context, o.repeats, [&] { lstm.forward(x, Pass::training_with(stream)); });
    const double backward = best_time(context, o.repeats, [&] { lstm.backward(dy, &dx); });
    fmt::print("{:>3} {:>12.1f} {:>9.1f} {:>12.1f} {:>9.1f} {:>14.1f}\n", batch, forward * 1e3, flops / forward / 1e9,
               backward * 1e3, 2 * flops / backward / 1e9, (forward + backward) * 1e3 / (batch * o.steps));
    best_forward = std::min(best_forward, forward);
    best_backward = std::min(best_backward, backward);
  }
  // The bandwidth limit: forward reads every weight once; backward reads them once more (the input
  // gradient) and reads and writes their gradients (accumulated).
  double weight_bytes = 0;
  for (auto* p : lstm.parameters()) weight_bytes += double(p->value.numel() * sizeof(float));
  const double bandwidth = host_read_bandwidth(size_t(256) << 20, 3);
  const double limit_forward = weight_bytes / bandwidth, limit_backward = 3 * weight_bytes / bandwidth;
  fmt::print("weights {:.0f} MB; the host reads {:.1f} GB/s (measured now): limit forward {:.1f} ms, backward {:.1f} ms\n",
             weight_bytes / 1e6, bandwidth / 1e9, limit_forward * 1e3, limit_backward * 1e3);
  fmt::print("fastest batch: forward {:.2f}x, backward {:.2f}x, both {:.2f}x the bandwidth limit\n",
             best_forward / limit_forward, best_backward / limit_backward,
             (best_forward + best_backward) / (limit_forward + limit_backward));
}

struct StepBenchOptions {
  std::string device, config = std::string(MAGICVO_SOURCE_DIR) + "/configs/paper.yaml";
  std::string torch_script = std::string(MAGICVO_SOURCE_DIR) + "/scripts/torch_magicvo.py";
  size_t batch = 1, steps = 6;
  int repeats = 2;
  bool skip_torch = false, json = false;
};

// The work of each stage of one training step, for its rate: FLOPs (multiply-adds count two) for
// the layers, bytes moved for the streaming passes.
struct StageWork {
  double flops = 0, bytes = 0;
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

double peak_rss_mib(int who) {
  rusage usage{};
  getrusage(who, &usage);
  return double(usage.ru_maxrss) / 1024.0;  // Linux reports KiB
}

// One full training step (forward, loss, backward, clipping, the optimizer) of the configured
// model, next to PyTorch's time for the same step measured in the same run by
// scripts/torch_magicvo.py (when python3-torch is installed). Then the same step once more with
// the per-stage profile on (runtime/profile.hpp), whose stages wait for the device at each end.
// The step's best time over the repeats, and the stages of its fastest profiled run.
struct StepMeasurement {
  double seconds = 0, profiled = std::numeric_limits<double>::infinity();
  std::vector<StageProfile::Stage> stages;
  std::map<std::string, StageWork> work;
};

StepMeasurement measure_step(const StepBenchOptions& o, const Config& config, nlohmann::json& report) {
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
    fmt::print("device: {}; GEMM backend: {}\nconfig {}: {}x{} frames, encoder x{}, Bi-LSTM {}x{}, {} parameters; "
               "B={} T={}; {} {}\n",
               context.info().name, name_of(gemm_backend(context)), o.config, m.input_height,
               m.input_width, m.encoder.width_multiplier, m.lstm_layers, m.lstm_hidden, model.parameter_count(),
               o.batch, o.steps, name_of(config.optimizer.type),
               config.clip.max_norm > 0 ? std::string("+ clip ") + name_of(config.clip.scope) : "");
  auto step = [&] { synthetic.run(); };
  measured.seconds = best_time(context, o.repeats, step);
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
  return measured;  // the device memory is released before PyTorch runs
}

void report_step(const StepBenchOptions& o, const StepMeasurement& m, nlohmann::json& report) {
  const double pairs = double(o.batch * o.steps);
  report["step_seconds"] = m.seconds;
  report["seconds_per_pair"] = m.seconds / pairs;
  report["peak_rss_mib"] = peak_rss_mib(RUSAGE_SELF);
  report["profiled_step_seconds"] = m.profiled;
  nlohmann::json stage_rows = nlohmann::json::array();
  if (!o.json) {
    fmt::print("magicvo-cl: step {:.3f} s, {:.4f} s per pair, peak resident memory {:.0f} MiB\n", m.seconds, m.seconds / pairs,
               peak_rss_mib(RUSAGE_SELF));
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

// PyTorch's time for the same step, into the report; empty when measured, else why not.
std::string measure_torch_step(const StepBenchOptions& o, const Config& config, double ours, nlohmann::json& report) {
  const double pairs = double(o.batch * o.steps);
  std::string output;
  if (run_command("/usr/bin/python3 -c 'import torch'", output) != 0) {
    if (!o.json) fmt::print("pytorch: not measured (python3-torch is not installed: apt-get install python3-torch)\n");
    return "python3-torch is not installed";
  }
  const std::string yaml_path =
      (std::filesystem::temp_directory_path() / fmt::format("magicvo-bench-step-{}.yaml", ::getpid())).string();
  const std::string command = fmt::format("/usr/bin/python3 {} bench --threads {} --repeats {} {}", o.torch_script,
                                          std::max(1u, std::thread::hardware_concurrency()), o.repeats,
                                          torch_magicvo_arguments(config, o.batch, o.steps, yaml_path));
  const int status = run_command(command, output);
  std::filesystem::remove(yaml_path);
  const size_t at = output.find("step ");
  if (status != 0 || at == std::string::npos) {
    if (!o.json) fmt::print("pytorch: the script failed (status {}): {}\n", status, output);
    return fmt::format("the script failed (status {})", status);
  }
  const double theirs = std::stod(output.substr(at + 5));
  // The script reports its own peak (its VmHWM): the children's getrusage peak would count the
  // pages the child shared with this process between fork and exec.
  const size_t peak_at = output.find("peak resident ");
  const double their_peak = peak_at == std::string::npos ? 0.0 : std::stod(output.substr(peak_at + 14));
  report["pytorch"] = {{"measured", true},
                       {"step_seconds", theirs},
                       {"seconds_per_pair", theirs / pairs},
                       {"peak_rss_mib", their_peak},
                       {"output", output}};
  report["ratio"] = ours / theirs;
  if (!o.json) {
    fmt::print("pytorch (same step, same machine, this run): {}", output);
    fmt::print("ratio magicvo-cl / pytorch: {:.2f} (above 1: slower than PyTorch)\n", ours / theirs);
  }
  return "";
}

void bench_step(const StepBenchOptions& o) {
  const Config config = load_config(o.config);
  nlohmann::json report;
  const StepMeasurement measured = measure_step(o, config, report);
  report_step(o, measured, report);
  const std::string why = o.skip_torch ? "--no-torch" : measure_torch_step(o, config, measured.seconds, report);
  if (!why.empty()) report["pytorch"] = {{"measured", false}, {"why", why}};
  if (o.json) fmt::print("{}\n", report.dump(2));
}

struct MemoryBenchOptions {
  std::string device;
  size_t megabytes = 512;
  int repeats = 3;
};

// The memory bandwidth the step's streaming passes can reach: the host's own (a multi-threaded
// read and a copy, as STREAM measures them; the limit on a CPU device) beside the device's fill,
// copy, the gradient norm's reduction and the optimizer's update, each in GB/s of bytes moved.
void bench_memory(const MemoryBenchOptions& o) {
  Context context = Context::open(o.device);
  const size_t n = o.megabytes * (size_t(1) << 20) / sizeof(float);
  // Two host arrays, and on the device x, y, the parameter's value and gradient, Adam's two
  // moments and Adagrad's sums: nine arrays. A CPU device's memory is the host's.
  const uint64_t host_bytes = uint64_t(2 + (context.info().is_cpu ? 7 : 0)) * n * sizeof(float);
  const uint64_t available = host_available_bytes();
  if (available > 0 && host_bytes > available)
    fail("bench memory --megabytes {}: needs {:.1f} GiB of host memory ({} arrays of {} MiB{}), {:.1f} GiB are "
         "available; ask for at most {} MiB",
         o.megabytes, double(host_bytes) / (1 << 30), context.info().is_cpu ? 9 : 2, o.megabytes,
         context.info().is_cpu ? ", the CPU device's among them" : "", double(available) / (1 << 30),
         available / (context.info().is_cpu ? 9 : 2) >> 20);
  context.check_allocation(7 * uint64_t(n) * sizeof(float), fmt::format("bench memory's 7 device arrays of {} MiB", o.megabytes));
  const unsigned threads = std::max(1u, std::thread::hardware_concurrency());
  fmt::print("device: {}; {} MiB float32 arrays; best of {} runs; {} host threads\n", context.info().name,
             o.megabytes, o.repeats, threads);
  fmt::print("{:<44} {:>10} {:>9}\n", "pass (bytes moved per element)", "ms", "GB/s");
  auto row = [&](const std::string& name, double bytes_per_element, double seconds) {
    fmt::print("{:<44} {:>10.2f} {:>9.1f}\n", name, seconds * 1e3, bytes_per_element * double(n) / seconds / 1e9);
  };
  row("host read (sum of squares, 4)", 4, double(n * sizeof(float)) / host_read_bandwidth(n * sizeof(float), o.repeats));
  {
    std::vector<float> a(n, 1.0f), b(n, 0.0f);
    row("host copy (memcpy, 8)", 8, best_host_time(n, o.repeats, [&](size_t begin, size_t end) {
          std::memcpy(b.data() + begin, a.data() + begin, (end - begin) * sizeof(float));
        }));
  }
  Tensor<float> x(context, {n}), y(context, {n});
  x.fill(0.5f);
  row("device fill (4)", 4, best_time(context, o.repeats, [&] { y.fill(0.0f); }));
  row("device copy (8)", 8, best_time(context, o.repeats, [&] { y.copy_from(x); }));
  row("device gradient norm, sum of squares (4)", 4, best_time(context, o.repeats, [&] { sum_of_squares(x); }));
  OptimizerConfig adam;
  adam.type = OptimizerType::kAdam;
  Parameter<float> parameter(context, "p", {n});
  parameter.grad.fill(0.01f);
  auto optimizer = make_optimizer<float>(adam, {&parameter});
  row("device adam update (p, g, m, v; 28)", 28, best_time(context, o.repeats, [&] { optimizer->step(); }));
  OptimizerConfig adagrad;
  auto adagrad_optimizer = make_optimizer<float>(adagrad, {&parameter});
  row("device adagrad update (p, g, sum; 20)", 20, best_time(context, o.repeats, [&] { adagrad_optimizer->step(); }));
}

struct DataBenchOptions {
  std::string config, data;
  size_t batches = 20;
};

// The loader with and without its background thread: the time to prepare a batch, and how long the
// consumer waits per batch when each batch is followed by device work of the same length.
void bench_data(const DataBenchOptions& o) {
  Config config = load_config(o.config);
  if (!o.data.empty()) config.data.root = o.data;
  const DataConfig& d = config.data;
  auto split = std::make_shared<Split>(open_split(d.root, parse_sequence_list(d.train), true, d.camera));
  const FrameSize size{config.model.input_width, config.model.input_height};
  const NormalizationStats stats = cached_stats(d.root, split->sequences, size, d.stats_every);
  LoaderOptions options{d.batch, d.steps, d.stride, config.seed, d.shuffle, 0, false};
  double synchronous = 0;
  {
    WindowLoader loader(split, size, stats, options);
    const auto start = std::chrono::steady_clock::now();
    for (size_t i = 0; i < o.batches; ++i) loader.next();
    synchronous = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count() / o.batches;
  }
  options.prefetch = std::max<size_t>(d.prefetch, 1);
  WindowLoader loader(split, size, stats, options);
  const auto work = std::chrono::duration<double>(synchronous * 1.2);
  loader.next();  // the first batch is never hidden
  const double waited_before = loader.waited_seconds();
  for (size_t i = 1; i < o.batches; ++i) {
    std::this_thread::sleep_for(work);  // stands in for the device's training step
    loader.next();
  }
  const double waited = (loader.waited_seconds() - waited_before) / (o.batches - 1);
  fmt::print("data {}: B={} T={} at {}x{}, {} batches\n", d.root, d.batch, d.steps, size.height, size.width, o.batches);
  fmt::print("preparing a batch (decode, resize, normalise): {:.1f} ms\n", synchronous * 1e3);
  fmt::print("with prefetch {} and {:.1f} ms of device work per batch: waited {:.2f} ms per batch ({:.1f}% of the "
             "preparation time)\n",
             options.prefetch, synchronous * 1.2e3, waited * 1e3, 100 * waited / synchronous);
}

}  // namespace


struct RanksBenchOptions {
  std::string device, config = std::string(MAGICVO_SOURCE_DIR) + "/configs/demo.yaml";
  size_t batch = 0, steps = 0;  // 0: the config's data.batch and data.steps
  double bucket_mb = 0;         // 0: the config's distributed.bucket_mb
  int repeats = 5;
  bool json = false;
};

// A data-parallel training step as `mpirun -np N magicvo train` runs it: each rank its share of
// the global batch, the gradients summed over the ranks in buckets, with the exchange overlapped
// with backward and after it, alternately, so the two are timed side by side. Without mpirun: the
// single-process step, for the comparison (scripts/bench_ranks.sh runs both).
// One way of exchanging gradients, timed: its step times and, per step, the time spent summing
// and the part of it backward did not hide.
struct ExchangeMode {
  const char* name;
  GradientExchange<float>* exchange;
  std::vector<double> seconds;
  double exchanged = 0, exposed = 0;
};

// The root's table (or JSON) of the modes' median step times and exchange shares.
void report_ranks(const RanksBenchOptions& o, const Context& context, const std::vector<ExchangeMode>& modes,
                  size_t global, size_t steps, size_t gradients, size_t buckets) {
  const Communicator& world = Communicator::world();
  auto median = [](std::vector<double> v) {
    std::sort(v.begin(), v.end());
    return v.size() % 2 ? v[v.size() / 2] : 0.5 * (v[v.size() / 2 - 1] + v[v.size() / 2]);
  };
  nlohmann::json report;
  report["config"] = o.config;
  report["device"] = context.info().name;
  report["ranks"] = world.size();
  report["global_batch"] = global;
  report["steps"] = steps;
  report["gradients"] = gradients;
  report["buckets"] = buckets;
  for (const auto& mode : modes) {
    nlohmann::json m;
    m["step_seconds"] = median(mode.seconds);
    m["exchange_seconds"] = mode.exchanged;
    m["exposed_seconds"] = mode.exposed;
    m["pairs_per_second"] = double(global * steps) / median(mode.seconds);
    report["modes"][mode.name] = m;
  }
  if (o.json) {
    fmt::print("{}\n", report.dump());
    return;
  }
  fmt::print("{}: global batch {} (T={}) over {} rank{} on {}; {} gradients ({:.1f} MB){}\n", o.config, global, steps,
             world.size(), world.size() > 1 ? "s" : "", context.info().name, gradients, gradients * 4e-6,
             buckets ? fmt::format(" in {} buckets", buckets) : std::string());
  fmt::print("{:<12} {:>10} {:>10} {:>12} {:>14} {:>10}\n", "", "step (s)", "pairs/s", "summing (s)", "not hidden (s)",
             "share");
  for (const auto& mode : modes) {
    const double step = median(mode.seconds);
    fmt::print("{:<12} {:>10.4f} {:>10.1f} {:>12.4f} {:>14.4f} {:>9.1f}%\n", mode.name, step,
               double(global * steps) / step, mode.exchanged, mode.exposed, 100 * mode.exposed / step);
  }
  if (modes.size() == 2)
    fmt::print("overlap: step time {:.3f}x of exchanging after backward (median of {} steps each, interleaved)\n",
               median(modes[0].seconds) / median(modes[1].seconds), o.repeats);
}

void bench_ranks(const RanksBenchOptions& o) {
  Communicator& world = Communicator::world();
  const Config config = load_config(o.config);
  world.set_timeout(config.distributed.timeout_seconds);
  const size_t global = o.batch ? o.batch : config.data.batch, steps = o.steps ? o.steps : config.data.steps;
  if (global < size_t(world.size()))
    fail("bench ranks: a global batch of {} windows leaves some of the {} ranks without one", global, world.size());
  const BatchShare share = batch_share(global, world.rank(), world.size());
  SyntheticStep synthetic(device_of_rank(world, o.device, config.distributed.devices), config, GemmChoice::kConfigured,
                          share.count, steps);
  Context& context = synthetic.context;
  if (world.distributed()) synthetic.stream.batch_first = share.first, synthetic.stream.batch_total = global;
  const ParameterList<float> parameters = synthetic.model.parameters();
  const size_t bucket_bytes = size_t((o.bucket_mb > 0 ? o.bucket_mb : config.distributed.bucket_mb) * 1048576.0);
  std::unique_ptr<GradientExchange<float>> overlapped, after;
  if (world.distributed()) {
    overlapped = std::make_unique<GradientExchange<float>>(world, parameters, ExchangeOptions{bucket_bytes, true});
    after = std::make_unique<GradientExchange<float>>(world, parameters, ExchangeOptions{bucket_bytes, false});
  }
  std::vector<ExchangeMode> modes;
  if (world.distributed())
    modes = {{"overlap on", overlapped.get(), {}}, {"overlap off", after.get(), {}}};
  else
    modes = {{"one process", nullptr, {}}};
  for (auto& mode : modes) synthetic.run(mode.exchange), context.finish();  // warm-up: kernels, buffers
  for (auto& mode : modes)
    if (mode.exchange) mode.exchanged = -mode.exchange->exchange_seconds(), mode.exposed = -mode.exchange->exposed_seconds();
  for (int r = 0; r < o.repeats; ++r)
    for (auto& mode : modes) {
      world.barrier("starting a timed step");
      const auto start = std::chrono::steady_clock::now();
      synthetic.run(mode.exchange);
      context.finish();
      mode.seconds.push_back(std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count());
    }
  for (auto& mode : modes)
    if (mode.exchange)
      mode.exchanged = (mode.exchanged + mode.exchange->exchange_seconds()) / o.repeats,
      mode.exposed = (mode.exposed + mode.exchange->exposed_seconds()) / o.repeats;
  if (!world.is_root()) return;
  size_t gradients = 0;
  for (auto* p : parameters) gradients += p->grad.numel();
  report_ranks(o, context, modes, global, steps, gradients, overlapped ? overlapped->bucket_count() : 0);
}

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
  lstm_command->add_option("--batch", lstm_options->batches, "batch sizes to measure")->delimiter(',');
  lstm_command->callback([lstm_options] { bench_lstm(*lstm_options); });

  auto* step_command = bench->add_subcommand("step", "One full training step, beside PyTorch's time for it");
  auto step_options = std::make_shared<StepBenchOptions>();
  add_device_option(*step_command, step_options->device);
  step_command->add_option("--config,-c", step_options->config, "model configuration")->check(CLI::ExistingFile);
  step_command->add_option("--batch", step_options->batch, "windows per step")->check(positive());
  step_command->add_option("--steps", step_options->steps, "frame pairs per window (T)")->check(positive());
  step_command->add_option("--repeats", step_options->repeats, "timed runs")->check(positive());
  step_command->add_option("--torch-script", step_options->torch_script, "scripts/torch_magicvo.py");
  step_command->add_flag("--no-torch", step_options->skip_torch, "do not run the PyTorch baseline");
  step_command->add_flag("--json", step_options->json, "print one JSON object instead of the table");
  step_command->callback([step_options] { bench_step(*step_options); });

  auto* ranks_command = bench->add_subcommand(
      "ranks", "A data-parallel step (run with mpirun -np N): time, communication share, the overlap's gain");
  auto ranks_options = std::make_shared<RanksBenchOptions>();
  add_device_option(*ranks_command, ranks_options->device);
  ranks_command->add_option("--config,-c", ranks_options->config, "configuration (default: configs/demo.yaml)")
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
