// `magicvo devices`: every OpenCL platform and device, and which one a run would use.
#include <fmt/format.h>

#include <cstdlib>
#include <string>

#include "blas/gemm.hpp"
#include "runtime/device.hpp"
#include "trainers/cli/commands.hpp"

namespace magicvo::cli {

CLI::Option* add_device_option(CLI::App& command, std::string& spec) {
  return command.add_option("--device,-d", spec,
                            "OpenCL device: P:D index (see `magicvo devices`) or part of its name; default "
                            "$MAGICVO_DEVICE, else the first GPU, else the first device");
}

void add_devices_command(CLI::App& app) {
  auto* command = app.add_subcommand("devices", "List OpenCL platforms and devices");
  auto spec = std::make_shared<std::string>();
  add_device_option(*command, *spec);
  command->callback([spec] {
    const auto devices = enumerate_devices();
    fmt::print("{}", format_device_table(devices));
    const DeviceEntry& chosen = choose_device(devices, device_spec_from(*spec));
    fmt::print("selected: {} {}\n", chosen.index_label(), chosen.name);
    fmt::print("host GEMM on CPU devices: {}\n", host_code_paths());
  });
}

namespace {
CLI::Validator number_check(const char* rule, bool (*holds)(double)) {
  return CLI::Validator(
      [rule, holds](std::string& text) {
        char* end = nullptr;
        const double value = std::strtod(text.c_str(), &end);
        if (end == text.c_str() || *end != '\0') return std::string();  // not a number: CLI11's conversion says so
        return holds(value) ? std::string() : std::string("must be ") + rule + ", got " + text;
      },
      "", rule);
}
}  // namespace

CLI::Validator not_negative() {
  return number_check("0 or more", [](double value) { return value >= 0; });
}

CLI::Validator positive() {
  return number_check("above 0", [](double value) { return value > 0; });
}

}  // namespace magicvo::cli
