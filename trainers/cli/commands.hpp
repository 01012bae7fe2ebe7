#pragma once
// Each subcommand of `magicvo` registers itself on the application here; main.cpp only wires them.
#include <CLI/CLI.hpp>

#include <string>

namespace magicvo::cli {

void add_devices_command(CLI::App& app);
void add_bench_command(CLI::App& app);
void add_gradcheck_command(CLI::App& app);
void add_data_commands(CLI::App& app);
void add_metrics_command(CLI::App& app);
void add_train_commands(CLI::App& app);
void add_tune_command(CLI::App& app);

// Adds the --device option every device-using command shares; see choose_device for its forms.
CLI::Option* add_device_option(CLI::App& command, std::string& spec);

// A number of 0 or more, and one above 0. CLI11's NonNegativeNumber and PositiveNumber say "not in
// range 0.000000 to" the largest double, written out in 300 digits.
CLI::Validator not_negative();
CLI::Validator positive();

}  // namespace magicvo::cli
