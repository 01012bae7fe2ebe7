// `magicvo bench data`: the data loader's time to prepare a batch, and the wait that is left with
// prefetching.
#include <fmt/format.h>

#include <algorithm>
#include <chrono>
#include <memory>
#include <thread>

#include "trainers/config.hpp"
#include "datasets/loader.hpp"
#include "trainers/cli/bench/benchmarks.hpp"

namespace magicvo::cli {

// The loader with and without its background thread: the time to prepare a batch, and how long the
// consumer waits per batch when each batch is followed by device work of the same length.
void bench_data(const DataBenchOptions& o) {
  Config config = load_config(o.config);
  if (!o.data.empty()) config.data.root = o.data;
  const DataConfig& d = config.data;
  auto split = std::make_shared<Split>(open_split(d.root, parse_sequence_list(d.train), true, sequence_source(d)));
  const FrameSize size = frame_size(config);
  const NormalizationStats stats = cached_stats(d.root, split->sequences, size, d.stats_every);
  LoaderOptions options;  // no prefetch and no cache: the benchmark times the loading itself
  options.batch = d.batch, options.steps = d.steps, options.stride = d.stride;
  options.seed = config.seed, options.shuffle = d.shuffle, options.prefetch = 0;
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

}  // namespace magicvo::cli
