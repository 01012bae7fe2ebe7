// `magicvo bench memory`: memory bandwidth, the host's own (read, copy) beside the device's
// streaming passes (fill, copy, the gradient norm, the optimizers' updates).
#include <fmt/format.h>

#include <algorithm>
#include <cstdint>
#include <cstring>
#include <string>
#include <thread>
#include <vector>

#include "core/process.hpp"
#include "optim/grad_clip.hpp"
#include "optim/optimizer.hpp"
#include "core/error.hpp"
#include "trainers/cli/bench/benchmarks.hpp"
#include "trainers/cli/bench/measure.hpp"
#include "trainers/cli/timing.hpp"

namespace magicvo::cli {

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

}  // namespace magicvo::cli
