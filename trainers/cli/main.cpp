// `magicvo`: the command-line front end. Errors of any layer reach here as exceptions; they are
// printed with what failed and the program exits non-zero.
#include <cstdio>

#include "core/error.hpp"
#include "dist/communicator.hpp"
#include "runtime/opencl.hpp"
#include "trainers/cli/commands.hpp"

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
  return 0;
}
