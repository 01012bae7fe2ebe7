// `magicvo tune`: GEMM parameters for a device CLBlast's database does not know, found on the
// shapes one training step of the configured model runs (lib/blas/gemm_tuning.hpp), stored where
// later runs on the device load them, and the step timed with and without them, side by side.
#include <fmt/format.h>

#include <cstdlib>

#include "blas/gemm.hpp"
#include "blas/gemm_tuning.hpp"
#include "trainers/config.hpp"
#include "trainers/cli/commands.hpp"
#include "trainers/cli/shipped_files.hpp"
#include "trainers/cli/synthetic_step.hpp"
#include "trainers/cli/timing.hpp"

namespace magicvo::cli {

namespace {

struct TuneCommandOptions {
  std::string device, config = shipped_file("configs/demo.yaml"), output;
  double minutes = 5;
  size_t batch = 0, steps = 0, candidates = 0;
  uint64_t seed = 1;
};

void tune(const TuneCommandOptions& o) {
  const Config config = load_config(o.config);
  const size_t batch = o.batch ? o.batch : config.data.batch, steps = o.steps ? o.steps : config.data.steps;
  const std::string output = o.output.empty() ? gemm_tuning_file() : o.output;
  check_gemm_tuning_writable(output);  // before the search, not after it
  read_gemm_tuning(output);            // and a broken file is named before, too
  SyntheticStep step(o.device, config, GemmChoice::kClblast, batch, steps);  // the parameters are CLBlast's
  Context& context = step.context;
  fmt::print("device: {} ({}, driver {})\nconfig {}: B={} T={}; searching for {:.1f} min; results to {}\n",
             context.info().name, context.info().platform_name, context.info().driver_version, o.config, batch, steps,
             o.minutes, output);
  if (context.info().is_cpu && config.gemm_backend != GemmBackend::kClblast)
    fmt::print("note: on a CPU device GEMMs run on the host BLAS unless gemm.backend is clblast; these parameters "
               "serve that backend\n");
  std::vector<GemmShape> sequence;
  {
    GemmShapeRecording recording;
    step.run();
    context.finish();
    sequence = recording.sequence();
  }
  TuneOptions options;
  options.seconds = o.minutes * 60;
  options.max_candidates = o.candidates;
  options.seed = o.seed;
  options.progress = [](const std::string& line) {
    fmt::print("{}\n", line);
    std::fflush(stdout);
  };
  const DeviceGemmTuning tuned = tune_gemm(context, sequence, options);
  write_gemm_tuning(output, tuned);
  fmt::print("{} of the classes keep a tuned set; written to {}\n", tuned.classes.size(), output);
  // The step with the device's default parameters and with the tuned ones, side by side.
  const GemmTuning fallback = default_gemm_tuning(context);
  set_gemm_tuning(context, fallback);
  const double default_step = best_time(context, 2, [&] { step.run(); });
  ::setenv("MAGICVO_GEMM_TUNING_FILE", output.c_str(), 1);  // this process loads what it wrote
  reload_gemm_tuning(context);
  const double tuned_step = best_time(context, 2, [&] { step.run(); });
  fmt::print("training step ({}, GEMM backend clblast): {:.3f} s with the {}, {:.3f} s with {}: ratio {:.2f}\n",
             context.info().name, default_step, gemm_tuning_name(fallback), tuned_step,
             gemm_tuning_name(gemm_tuning(context)), tuned_step / default_step);
}

}  // namespace

void add_tune_command(CLI::App& app) {
  auto* command = app.add_subcommand(
      "tune", "Search CLBlast GEMM parameters for this device on the configured model's shapes, and store them");
  auto o = std::make_shared<TuneCommandOptions>();
  add_device_option(*command, o->device);
  command->add_option("--config,-c", o->config, "model configuration (its model and data sections)")
      ->capture_default_str()
      ->check(CLI::ExistingFile);
  command->add_option("--minutes", o->minutes, "time for the whole search")->check(CLI::Range(0.0, 1e4));
  command->add_option("--batch", o->batch, "windows per step (default: the config's)")->check(positive());
  command->add_option("--steps", o->steps, "frame pairs per window (default: the config's)")->check(positive());
  command->add_option("--candidates", o->candidates, "at most this many sets per shape class (default: no limit)");
  command->add_option("--seed", o->seed, "order of the random search");
  command->add_option("--output,-o", o->output, "tuning file (default: " + gemm_tuning_file() + ")");
  command->callback([o] { tune(*o); });
}

}  // namespace magicvo::cli
