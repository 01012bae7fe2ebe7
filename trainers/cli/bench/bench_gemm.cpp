// `magicvo bench gemm`: CLBlast SGEMM's rate on the model's GEMM shapes with the database's, the
// pinned and (after `magicvo tune`) the tuned parameters, side by side.
#include <fmt/format.h>

#include <string>
#include <vector>

#include "blas/gemm.hpp"
#include "trainers/cli/bench/benchmarks.hpp"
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

}  // namespace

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

}  // namespace magicvo::cli
