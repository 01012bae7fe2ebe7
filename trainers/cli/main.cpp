// `magicvo`: the command-line front end. Errors of any layer reach here as exceptions; they are
// printed with what failed and the program exits non-zero.
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <string>

#include "core/error.hpp"
#include "dist/communicator.hpp"
#include "io/output_file.hpp"
#include "runtime/opencl.hpp"
#include "trainers/cli/commands.hpp"

namespace {

// Every floating-point option of every command refuses NaN and infinity: CLI11 reads "nan" and
// "inf" as numbers, and its range checks let NaN through (`tune --minutes nan` never stopped).
// Applied by the options' type, so an option added later is covered too.
void refuse_non_finite_numbers(CLI::App& app) {
  const CLI::Validator finite(
      [](std::string& text) {
        char* end = nullptr;
        const double value = std::strtod(text.c_str(), &end);
        if (end != text.c_str() && *end == '\0' && !std::isfinite(value))
          return "must be a finite number, got '" + text + "'";
        return std::string();
      },
      "", "finite number");
  for (CLI::Option* option : app.get_options())
    if (option->get_type_name().find("FLOAT") != std::string::npos)
      option->transform(finite);  // first, before any range check (whose message prints 300 digits)
  for (CLI::App* command : app.get_subcommands([](CLI::App*) { return true; })) refuse_non_finite_numbers(*command);
}

}  // namespace

int main(int argc, char** argv) {
  CLI::App app{"MagicVO-CL: train and evaluate MagicVO visual odometry on any OpenCL device", "magicvo"};
  app.require_subcommand(1);
  magicvo::cli::add_devices_command(app);
  magicvo::cli::add_bench_command(app);
  magicvo::cli::add_gradcheck_command(app);
  magicvo::cli::add_data_commands(app);
  magicvo::cli::add_metrics_command(app);
  magicvo::cli::add_train_commands(app);
  magicvo::cli::add_tune_command(app);
  refuse_non_finite_numbers(app);
  // Under mpirun, `train` and `bench ranks` share the work; any other command would run once per
  // rank, over the same files.
  const std::string command = argc > 1 ? argv[1] : "", sub = argc > 2 ? argv[2] : "";
  if (magicvo::Communicator::launched_size() > 1 && command != "train" && !(command == "bench" && sub == "ranks")) {
    std::fprintf(stderr, "error: `magicvo %s` runs in one process; of the commands only `train` and `bench ranks` "
                         "run on several ranks (mpirun -np 1, or no mpirun)\n", command.c_str());
    return 2;
  }
  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& error) {
    return app.exit(error);
  } catch (const cl::Error& error) {
    const std::string message = "OpenCL: " + magicvo::describe(error);
    magicvo::Communicator::abort_job_if_distributed(message);  // the other ranks stop too
    std::fprintf(stderr, "error: %s\n", message.c_str());
    return 1;
  } catch (const std::exception& error) {
    magicvo::Communicator::abort_job_if_distributed(error.what());
    std::fprintf(stderr, "error: %s\n", error.what());
    return 1;
  }
  // What the command printed must have reached standard output (a full disk, /dev/full).
  return magicvo::flush_standard_output() ? 0 : 1;
}
