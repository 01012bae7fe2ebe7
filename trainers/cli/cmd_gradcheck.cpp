// `magicvo gradcheck`: every kernel's gradients against central finite differences on the chosen
// device, as a table; the exit status is non-zero when any check fails.
#include <fmt/format.h>

#include "core/error.hpp"
#include "gradcheck/checks.hpp"
#include "trainers/cli/commands.hpp"

namespace magicvo::cli {

void add_gradcheck_command(CLI::App& app) {
  auto* command = app.add_subcommand("gradcheck", "Check every kernel's gradients against finite differences");
  struct Options {
    std::string device, layer;
    bool force_float = false;
  };
  auto options = std::make_shared<Options>();
  add_device_option(*command, options->device);
  std::string layers;
  for (const auto& name : gradient_check_layers()) layers += (layers.empty() ? "" : ", ") + name;
  command->add_option("--layer,-l", options->layer, "check only this layer (" + layers + ")");
  command->add_flag("--float", options->force_float,
                    "check the float32 kernels (with float tolerances) even where the device has fp64");
  command->callback([options] {
    Context context = Context::open(options->device);
    fmt::print("device: {} ({})\n", context.info().name, context.info().index_label());
    const GradCheckReport report = run_gradient_checks(context, options->layer, options->force_float);
    fmt::print("{}", format_gradient_report(report));
    if (const std::string failure = report.failure(); !failure.empty()) fail("{}", failure);
    size_t inconclusive = 0;
    for (const auto& [c, row] : report.rows) inconclusive += row.conclusive() ? 0 : 1;
    fmt::print("{} passed, 0 failed", report.rows.size() - inconclusive);
    if (inconclusive)
      fmt::print(", {} with no usable point (every perturbation crossed a LeakyReLU kink; run in double)", inconclusive);
    fmt::print("\n");
  });
}

}  // namespace magicvo::cli
