// `magicvo`: the command-line front end. Errors of any layer reach here as exceptions; they are
// printed with what failed and the program exits non-zero.
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <string>
#include <vector>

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

// Levenshtein distance, for "did you mean".
size_t edit_distance(const std::string& a, const std::string& b) {
  std::vector<size_t> row(b.size() + 1);
  for (size_t j = 0; j <= b.size(); ++j) row[j] = j;
  for (size_t i = 1; i <= a.size(); ++i) {
    size_t diagonal = row[0];
    row[0] = i;
    for (size_t j = 1; j <= b.size(); ++j) {
      const size_t above = row[j];
      row[j] = std::min({row[j] + 1, row[j - 1] + 1, diagonal + (a[i - 1] != b[j - 1])});
      diagonal = above;
    }
  }
  return row[b.size()];
}

// CLI11 answers an unknown command with "A subcommand is required": name the word instead, with
// the commands there are and the nearest one.
bool known_command(CLI::App& app, const std::string& word) {
  if (word.empty() || word[0] == '-') return true;  // an option: CLI11 says what it thinks of it
  std::string names, nearest;
  size_t best = std::string::npos;
  for (CLI::App* command : app.get_subcommands([](CLI::App*) { return true; })) {
    if (command->get_name() == word) return true;
    names += (names.empty() ? "" : ", ") + command->get_name();
    const size_t distance = edit_distance(word, command->get_name());
    if (distance < best) best = distance, nearest = command->get_name();
  }
  std::fprintf(stderr, "error: unknown command '%s'%s (the commands: %s; magicvo --help says more)\n", word.c_str(),
               best <= 2 ? (", did you mean '" + nearest + "'?").c_str() : "", names.c_str());
  return false;
}

// The program's last word on an error. Under mpirun every rank's errors reach one stream, so each
// names its rank (before MPI is up as well: a config refused by every rank).
int report_error(const std::string& message) {
  magicvo::Communicator::abort_job_if_distributed(message);  // the other ranks stop too
  std::fprintf(stderr, "error: %s%s\n", magicvo::Communicator::rank_prefix().c_str(), message.c_str());
  return 1;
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
  if (argc > 1 && !known_command(app, argv[1])) return 2;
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
    return report_error("OpenCL: " + magicvo::describe(error));
  } catch (const std::filesystem::filesystem_error& error) {
    return report_error(magicvo::describe(error));
  } catch (const std::exception& error) {
    return report_error(error.what());
  }
  // What the command printed must have reached standard output (a full disk, /dev/full).
  return magicvo::flush_standard_output() ? 0 : 1;
}
