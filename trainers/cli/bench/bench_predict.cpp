// `magicvo bench predict`: inference speed in frame pairs per second, beside PyTorch's eval-mode
// forward of the same model in the same run.
#include <fmt/format.h>
#include <nlohmann/json.hpp>

#include <memory>
#include <optional>
#include <random>
#include <string>
#include <vector>

#include "blas/gemm.hpp"
#include "core/error.hpp"
#include "datasets/kitti.hpp"
#include "io/input_file.hpp"
#include "trainers/cli/bench/benchmarks.hpp"
#include "trainers/cli/timing.hpp"
#include "trainers/config.hpp"
#include "trainers/evaluation.hpp"
#include "trainers/open_model.hpp"
#include "trainers/torch_baseline.hpp"

namespace magicvo::cli {

namespace {

// Frames already at the model's size, so resizing costs what it costs `predict` on such frames.
std::shared_ptr<FramePixels> synthetic_pixels(size_t count, size_t height, size_t width) {
  auto bytes = std::make_shared<std::vector<uint8_t>>(count * height * width * 3);
  std::mt19937 random(1);
  for (auto& b : *bytes) b = uint8_t(random() >> 24);
  auto pixels = std::make_shared<FramePixels>();
  pixels->data = bytes->data();
  pixels->count = count, pixels->height = height, pixels->width = width;
  pixels->owner = bytes;
  return pixels;
}

}  // namespace

// Two figures of ours: the eval-mode forward of one inference batch of windows (what PyTorch's
// figure is: the same batch, window and model), and `predict`'s whole path over a sequence of
// `pairs` pairs in memory (the loader's frame preparation, the passes, the trajectory).
void bench_predict(const PredictBenchOptions& o) {
  Config config = load_config(o.config);
  if (!o.skip_torch) check_regular_input(o.torch_script, "--torch-script");
  const size_t window = o.window ? o.window : inference_window(config);
  const size_t batch = o.batch ? o.batch : inference_batch(config);
  const size_t pairs = o.pairs ? o.pairs : 4 * window * batch;
  const ModelConfig& m = config.model;
  nlohmann::json report;
  double forward_pairs_per_second = 0;
  {
    OpenModel<float> opened = open_model<float>(o.device, config, GemmChoice::kConfigured);
    Context& context = *opened.context;
    MagicVO<float>& model = *opened.model;
    report = {{"device", context.info().name}, {"gemm_backend", name_of(gemm_backend(context))}, {"config", o.config},
              {"window", window}, {"batch", batch}, {"pairs", pairs}, {"parameters", model.parameter_count()}};
    if (!o.json)
      fmt::print("device: {}; GEMM: {}\nconfig {}: {}x{} frames, {} parameters; eval mode, {} window(s) of {} "
                 "pairs per pass; best of {}\n",
                 context.info().name, gemm_description(context), o.config, m.input_height, m.input_width,
                 model.parameter_count(), batch, window, o.repeats);
    Tensor<float> frames(context, {batch, window + 1, m.frame_channels, m.input_height, m.input_width});
    frames.fill(0.5f);
    const double forward = best_time(context, o.repeats, [&] { model.forward(frames, Pass::evaluation()); });
    forward_pairs_per_second = double(batch * window) / forward;

    KittiSequence sequence;
    sequence.id = "bench";
    sequence.pixels = synthetic_pixels(pairs + 1, m.input_height, m.input_width);
    sequence.width = int(m.input_width), sequence.height = int(m.input_height);
    const NormalizationStats stats;
    const double whole = best_time(context, o.repeats, [&] {
      predict_sequence(model, sequence, frame_size(config), stats, window, batch);
    });
    report["forward_seconds"] = forward;
    report["forward_pairs_per_second"] = forward_pairs_per_second;
    report["predict_seconds"] = whole;
    report["predict_pairs_per_second"] = double(pairs) / whole;
    if (!o.json)
      fmt::print("magicvo-cl: forward {:.4f} s, {:.2f} pairs per second; predict over {} pairs in memory: {:.2f} pairs "
                 "per second\n",
                 forward, forward_pairs_per_second, pairs, double(pairs) / whole);
  }  // the device memory is released before PyTorch runs
  std::string why, torch_output;
  if (o.skip_torch) {
    why = "--no-torch";
  } else {
    const TorchBenchmark run = run_torch_benchmark(o.torch_script, "bench-predict", config, batch, window, o.repeats);
    const std::optional<double> their_forward = run.number_after("forward ");
    why = run.why_not;
    torch_output = run.output;
    if (why.empty() && !their_forward) why = "the script failed (no forward time in its output)";
    if (why.empty()) {
      const double their_rate = double(batch * window) / *their_forward;
      report["pytorch"] = {{"measured", true}, {"forward_seconds", *their_forward},
                           {"forward_pairs_per_second", their_rate}, {"output", run.output}};
      report["ratio"] = forward_pairs_per_second / their_rate;
      if (!o.json)
        fmt::print("pytorch (same model, batch and window, this run): {}ratio magicvo-cl / pytorch pairs per second: "
                   "{:.2f} (above 1: faster than PyTorch)\n",
                   run.output, forward_pairs_per_second / their_rate);
    } else if (!o.json) {
      fmt::print("pytorch: not measured ({}){}\n", why, run.output.empty() ? "" : ": " + run.output);
    }
  }
  if (!why.empty()) report["pytorch"] = {{"measured", false}, {"why", why}, {"output", torch_output}};
  if (o.json) fmt::print("{}\n", report.dump(2));
  if (why.rfind("the script failed", 0) == 0)
    fail("bench predict: PyTorch's baseline {}: {} (its output is above, or under --json in pytorch.output; --no-torch skips it)",
         why, o.torch_script);
}

}  // namespace magicvo::cli
