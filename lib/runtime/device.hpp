#pragma once
// Lists the OpenCL platforms and devices and picks one from a user's specification.
#include <cstdint>
#include <string>
#include <vector>

#include "runtime/opencl.hpp"

namespace magicvo {

struct DeviceEntry {
  size_t platform_index = 0;
  size_t device_index = 0;
  std::string platform_name;
  std::string name;
  std::string vendor;
  std::string version;         // CL_DEVICE_VERSION
  std::string driver_version;  // CL_DRIVER_VERSION
  bool is_gpu = false;
  bool is_cpu = false;
  uint32_t compute_units = 0;
  size_t max_work_group_size = 0;  // CL_DEVICE_MAX_WORK_GROUP_SIZE (0 in entries made by hand)
  uint64_t global_memory_bytes = 0;
  uint64_t max_allocation_bytes = 0;
  bool fp64 = false;
  cl::Device device;  // empty in entries made by hand (tests of the selection rule)

  std::string index_label() const;  // "0:1"
  std::string type_label() const;   // "GPU", "CPU", "other"
};

// Every device of every platform, in platform then device order. Throws when there is no OpenCL
// platform at all, saying which Debian package brings a CPU implementation (PoCL).
std::vector<DeviceEntry> enumerate_devices();

// The environment variable that selects a device when no --device is given.
inline constexpr const char* kDeviceEnvVariable = "MAGICVO_DEVICE";

// The specification in force: `cli_value` when non-empty, else $MAGICVO_DEVICE, else "".
std::string device_spec_from(const std::string& cli_value);

// Picks a device. `spec` is "P:D" (platform and device index, as `magicvo devices` prints them),
// or a case-insensitive substring of the device name (the first match in listing order wins), or
// empty: the first GPU, else the first device. Throws, listing the devices, when nothing matches.
const DeviceEntry& choose_device(const std::vector<DeviceEntry>& devices, const std::string& spec);

// A table of the devices, as `magicvo devices` prints it.
std::string format_device_table(const std::vector<DeviceEntry>& devices);

}  // namespace magicvo
