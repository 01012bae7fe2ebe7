// `magicvo bench ...`: speed measurements. Figures that are compared are taken side by side in one
// run (the machines are shared and noisy) and printed with their ratio.
#include <fmt/format.h>

#include "blas/gemm.hpp"
#include "trainers/cli/commands.hpp"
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
  fmt::print("device: {}\nGEMM, row-major C = A·B, float32; best of {} runs after a warm-up\n", context.info().name,
             repeats);
  fmt::print("{:<30} {:>16} {:>16} {:>8}\n", "shape (MxNxK)", "database GF/s", "pinned GF/s", "ratio");
  for (const auto& shape : kGemmShapes) {
    Tensor<float> a(context, {shape.m, shape.k}), b(context, {shape.k, shape.n}), c(context, {shape.m, shape.n});
    a.fill(0.5f);
    b.fill(0.25f);
    const double flops = 2.0 * shape.m * shape.n * shape.k;
    double seconds[2];
    for (GemmTuning tuning : {GemmTuning::kDatabase, GemmTuning::kPinned}) {
      set_gemm_tuning(context, tuning);
      seconds[static_cast<int>(tuning)] = best_time(context, repeats, [&] {
        gemm(Transpose::kNo, Transpose::kNo, shape.m, shape.n, shape.k, 1.0f, a, shape.k, b, shape.n, 0.0f, c, shape.n);
      });
    }
    fmt::print("{:<30} {:>16.1f} {:>16.1f} {:>7.2f}x\n", shape.name, flops / seconds[0] / 1e9, flops / seconds[1] / 1e9,
               seconds[0] / seconds[1]);
  }
  set_gemm_tuning(context, GemmTuning::kPinned);
}

}  // namespace

void add_bench_command(CLI::App& app) {
  auto* bench = app.add_subcommand("bench", "Measure speed (side by side, with ratios)");
  bench->require_subcommand(1);
  auto* gemm_command = bench->add_subcommand("gemm", "CLBlast SGEMM on the model's shapes: database vs pinned parameters");
  struct Options {
    std::string device;
    int repeats = 3;
  };
  auto options = std::make_shared<Options>();
  add_device_option(*gemm_command, options->device);
  gemm_command->add_option("--repeats", options->repeats, "timed runs per figure (the best is kept)")
      ->check(CLI::PositiveNumber);
  gemm_command->callback([options] { bench_gemm(options->device, options->repeats); });
}

}  // namespace magicvo::cli
