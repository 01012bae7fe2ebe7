#include "runtime/device.hpp"

#include <algorithm>
#include <cctype>
#include <cstdlib>

#include "core/runtime_options.hpp"
#include "core/error.hpp"

namespace magicvo {

std::string describe(const cl::Error& error) {
  return fmt::format("{} failed: {} ({})", error.what(), opencl_status_name(error.err()), error.err());
}

std::string DeviceEntry::index_label() const { return fmt::format("{}:{}", platform_index, device_index); }

std::string DeviceEntry::type_label() const { return is_gpu ? "GPU" : is_cpu ? "CPU" : "other"; }

namespace {

std::string trimmed(std::string text) {
  // Drivers pad names with spaces and a trailing NUL.
  while (!text.empty() && (text.back() == '\0' || std::isspace(static_cast<unsigned char>(text.back()))))
    text.pop_back();
  size_t start = 0;
  while (start < text.size() && std::isspace(static_cast<unsigned char>(text[start]))) ++start;
  return text.substr(start);
}

std::string lowercase(std::string text) {
  std::transform(text.begin(), text.end(), text.begin(), [](unsigned char c) { return std::tolower(c); });
  return text;
}

constexpr const char* kNoPlatformHelp =
    "No OpenCL platform found. Install an OpenCL driver (ICD) for your device; for the CPU, Debian's "
    "package pocl-opencl-icd brings PoCL (apt-get install pocl-opencl-icd). `clinfo -l` lists what the "
    "OpenCL loader sees.";

}  // namespace

std::vector<DeviceEntry> enumerate_devices() {
  std::vector<cl::Platform> platforms;
  try {
    cl::Platform::get(&platforms);
  } catch (const cl::Error& error) {
    // The ICD loader reports CL_PLATFORM_NOT_FOUND_KHR (-1001) when no vendor file is installed.
    throw DeviceError(fmt::format("{} ({})", kNoPlatformHelp, describe(error)));
  }
  if (platforms.empty()) throw DeviceError(kNoPlatformHelp);

  std::vector<DeviceEntry> entries;
  for (size_t p = 0; p < platforms.size(); ++p) {
    std::vector<cl::Device> devices;
    try {
      platforms[p].getDevices(CL_DEVICE_TYPE_ALL, &devices);
    } catch (const cl::Error& error) {
      if (error.err() == CL_DEVICE_NOT_FOUND) continue;  // a platform with no device is not an error
      throw DeviceError(fmt::format("listing the devices of OpenCL platform {}: {}", p, describe(error)));
    }
    for (size_t d = 0; d < devices.size(); ++d) {
      const cl::Device& device = devices[d];
      DeviceEntry entry;
      entry.platform_index = p;
      entry.device_index = d;
      entry.platform_name = trimmed(platforms[p].getInfo<CL_PLATFORM_NAME>());
      entry.name = trimmed(device.getInfo<CL_DEVICE_NAME>());
      entry.vendor = trimmed(device.getInfo<CL_DEVICE_VENDOR>());
      entry.version = trimmed(device.getInfo<CL_DEVICE_VERSION>());
      entry.driver_version = trimmed(device.getInfo<CL_DRIVER_VERSION>());
      const cl_device_type type = device.getInfo<CL_DEVICE_TYPE>();
      entry.is_gpu = (type & CL_DEVICE_TYPE_GPU) != 0;
      entry.is_cpu = (type & CL_DEVICE_TYPE_CPU) != 0;
      entry.compute_units = device.getInfo<CL_DEVICE_MAX_COMPUTE_UNITS>();
      entry.max_work_group_size = device.getInfo<CL_DEVICE_MAX_WORK_GROUP_SIZE>();
      entry.global_memory_bytes = device.getInfo<CL_DEVICE_GLOBAL_MEM_SIZE>();
      entry.max_allocation_bytes = device.getInfo<CL_DEVICE_MAX_MEM_ALLOC_SIZE>();
      entry.fp64 = device.getInfo<CL_DEVICE_EXTENSIONS>().find("cl_khr_fp64") != std::string::npos;
      entry.device = device;
      entries.push_back(std::move(entry));
    }
  }
  if (entries.empty())
    throw DeviceError(fmt::format("{} OpenCL platform(s) found, but none has a device. {}", platforms.size(),
                            kNoPlatformHelp));
  return entries;
}

std::string device_spec_from(const std::string& cli_value) {
  if (!cli_value.empty()) return cli_value;
  return runtime_options().device;
}

namespace {

bool parse_index_spec(const std::string& spec, size_t& platform, size_t& device) {
  const size_t colon = spec.find(':');
  if (colon == std::string::npos || colon == 0 || colon + 1 == spec.size()) return false;
  auto all_digits = [](const std::string& s) {
    return !s.empty() && std::all_of(s.begin(), s.end(), [](unsigned char c) { return std::isdigit(c); });
  };
  const std::string p = spec.substr(0, colon), d = spec.substr(colon + 1);
  if (!all_digits(p) || !all_digits(d)) return false;
  platform = std::stoul(p);
  device = std::stoul(d);
  return true;
}

[[noreturn]] void no_match(const std::vector<DeviceEntry>& devices, const std::string& why) {
  throw DeviceError(fmt::format("{}. Available OpenCL devices (select with --device P:D, a part of the name, or ${}):\n{}",
                          why, kDeviceEnvVariable, format_device_table(devices)));
}

}  // namespace

const DeviceEntry& choose_device(const std::vector<DeviceEntry>& devices, const std::string& spec) {
  if (devices.empty()) throw DeviceError(kNoPlatformHelp);
  if (spec.empty()) {
    for (const auto& entry : devices)
      if (entry.is_gpu) return entry;
    return devices.front();
  }
  size_t platform = 0, device = 0;
  if (parse_index_spec(spec, platform, device)) {
    for (const auto& entry : devices)
      if (entry.platform_index == platform && entry.device_index == device) return entry;
    no_match(devices, fmt::format("No OpenCL device {}:{} (device spec '{}')", platform, device, spec));
  }
  const std::string needle = lowercase(spec);
  for (const auto& entry : devices)
    if (lowercase(entry.name).find(needle) != std::string::npos) return entry;
  no_match(devices, fmt::format("No OpenCL device whose name contains '{}'", spec));
}

std::string format_device_table(const std::vector<DeviceEntry>& devices) {
  size_t name_width = 6, vendor_width = 6;
  for (const auto& e : devices) {
    name_width = std::max(name_width, e.name.size());
    vendor_width = std::max(vendor_width, e.vendor.size());
  }
  std::string out = fmt::format("{:<5} {:<5} {:<{}} {:<{}} {:>5} {:>10} {:>4}  {}\n", "id", "type", "device", name_width,
                                "vendor", vendor_width, "units", "memory", "fp64", "platform / version");
  for (const auto& e : devices) {
    out += fmt::format("{:<5} {:<5} {:<{}} {:<{}} {:>5} {:>6.1f} GiB {:>4}  {} / {}\n", e.index_label(), e.type_label(),
                       e.name, name_width, e.vendor, vendor_width, e.compute_units,
                       static_cast<double>(e.global_memory_bytes) / (1024.0 * 1024.0 * 1024.0), e.fp64 ? "yes" : "no",
                       e.platform_name, e.version);
  }
  return out;
}

}  // namespace magicvo
