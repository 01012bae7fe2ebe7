// `magicvo bench lstm`: the Bi-LSTM's forward and backward, time and rate per batch size, beside
// the limit the host's read bandwidth sets.
#include <fmt/format.h>

#include <algorithm>
#include <cstddef>
#include <limits>

#include "blas/gemm.hpp"
#include "layers/lstm.hpp"
#include "trainers/cli/bench/benchmarks.hpp"
#include "trainers/cli/bench/measure.hpp"
#include "trainers/cli/timing.hpp"

namespace magicvo::cli {

// FLOPs of one LSTM direction-layer forward: input projection 2·B·T·4H·I, recurrence 2·B·(T-1)·4H·H;
// backward twice that (weight gradients and input gradients).
void bench_lstm(const LstmBenchOptions& o) {
  Context context = Context::open(o.device);
  LstmConfig config{o.input, o.hidden, o.layers, true, 0.5};
  Lstm<float> lstm(context, "lstm", config);
  HostRandom random(1);
  lstm.init_default(random);
  fmt::print("device: {}; GEMM: {}\nBi-LSTM I={} H={} layers={} T={}, dropout 0.5, float32; best of {} runs\n",
             context.info().name, gemm_description(context), o.input, o.hidden, o.layers, o.steps,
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

}  // namespace magicvo::cli
