// `magicvo bench ranks`: a data-parallel training step over MPI ranks, its time, the gradient
// exchange's share of it and the gain from overlapping the exchange with backward.
#include <fmt/format.h>
#include <nlohmann/json.hpp>

#include <algorithm>
#include <chrono>
#include <memory>
#include <string>
#include <vector>

#include "trainers/config.hpp"
#include "core/error.hpp"
#include "dist/communicator.hpp"
#include "dist/gradient_exchange.hpp"
#include "trainers/trainer.hpp"
#include "trainers/cli/bench/benchmarks.hpp"
#include "trainers/cli/synthetic_step.hpp"

namespace magicvo::cli {

namespace {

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

}  // namespace

// A data-parallel training step as `mpirun -np N magicvo train` runs it: each rank its share of
// the global batch, the gradients summed over the ranks in buckets, with the exchange overlapped
// with backward and after it, alternately, so the two are timed side by side. Without mpirun: the
// single-process step, for the comparison (scripts/bench_ranks.sh runs both).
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
  if (world.distributed()) synthetic.place = BatchPlace{share.first, global};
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

}  // namespace magicvo::cli
