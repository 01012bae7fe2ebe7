#include "runtime/context.hpp"

#include <clblast.h>

#include <algorithm>
#include <atomic>
#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <sstream>

#include "core/runtime_options.hpp"
#include "core/error.hpp"
#include "core/process.hpp"
#include "runtime/kernel_sources.hpp"

namespace magicvo {

namespace {
std::atomic<int> open_contexts{0};
}

Context::Context(const DeviceEntry& device) : info_(device) {
  if (info_.device.get() == nullptr) fail_as<DeviceError>("Context: device entry {} ('{}') has no OpenCL device handle", info_.index_label(), info_.name);
  try {
    context_ = cl::Context(info_.device);
    queue_ = cl::CommandQueue(context_, info_.device);
  } catch (const cl::Error& error) {
    fail_as<DeviceError>("opening OpenCL device {} ('{}'): {}", info_.index_label(), info_.name, describe(error));
  }
  // A CPU device's memory is the host's, shared with this process's own data: PoCL reports most of
  // the machine's RAM whatever is in use, and an allocation past what the host has left failed
  // inside PoCL (an assertion), not here. Allocations are checked against what is available now.
  if (info_.is_cpu)
    if (const uint64_t available = host_available_bytes(); available > 0 && available < info_.global_memory_bytes)
      info_.global_memory_bytes = available;
  ++open_contexts;
}

Context::~Context() {
  if (queue_() == nullptr) return;  // moved from
  attached_.clear();  // their threads may have work on this context's buffers: they finish first
  try {
    queue_.finish();
  } catch (const cl::Error& error) {  // a destructor must not throw; say it, the process is ending anyway
    std::fprintf(stderr, "warning: draining the OpenCL queue of '%s' at teardown: %s\n", info_.name.c_str(),
                 describe(error).c_str());
  }
  kernel_group_limits_.clear();
  scratch_ = cl::Buffer();
  kernels_.clear();
  programs_.clear();
  if (--open_contexts == 0) clblast::ClearCache();
}

Context Context::open(const std::string& spec) {
  const auto devices = enumerate_devices();
  return Context(choose_device(devices, device_spec_from(spec)));
}

size_t Context::reduction_group(size_t preferred) const {
  const size_t limit = info_.max_work_group_size ? std::min(preferred, info_.max_work_group_size) : preferred;
  size_t group = 1;
  while (group * 2 <= limit) group *= 2;
  return group;
}

// Asked once per kernel object: its group limit, and whether its local memory fits the device.
size_t Context::kernel_group_limit(const cl::Kernel& kernel) {
  auto found = kernel_group_limits_.find(kernel());
  if (found == kernel_group_limits_.end()) {
    size_t limit = kernel.getWorkGroupInfo<CL_KERNEL_WORK_GROUP_SIZE>(info_.device);
    if (info_.max_work_group_size) limit = std::min(limit, info_.max_work_group_size);
    const cl_ulong local = kernel.getWorkGroupInfo<CL_KERNEL_LOCAL_MEM_SIZE>(info_.device);
    const cl_ulong available = info_.device.getInfo<CL_DEVICE_LOCAL_MEM_SIZE>();
    if (local > available)
      fail_as<DeviceError>("OpenCL kernel '{}' needs {} bytes of local memory, over the {} of '{}' (CL_DEVICE_LOCAL_MEM_SIZE)",
           kernel.getInfo<CL_KERNEL_FUNCTION_NAME>(), local, available, info_.name);
    found = kernel_group_limits_.emplace(kernel(), std::max<size_t>(1, limit)).first;
  }
  return found->second;
}

void Context::check_group_fits(const cl::Kernel& kernel, size_t items) {
  const size_t limit = kernel_group_limit(kernel);
  if (items > limit)
    fail_as<DeviceError>("OpenCL kernel '{}' needs work-groups of {} items, over its limit of {} on '{}' (CL_KERNEL_WORK_GROUP_SIZE "
         "and CL_DEVICE_MAX_WORK_GROUP_SIZE)",
         kernel.getInfo<CL_KERNEL_FUNCTION_NAME>(), items, limit, info_.name);
}

std::pair<cl::NDRange, cl::NDRange> Context::work_shape(const cl::Kernel& kernel, const cl::NDRange& global) {
  size_t budget = std::min(kernel_group_limit(kernel), kPreferredGroup);
  const size_t dims = global.dimensions();
  size_t local[3] = {1, 1, 1}, rounded[3] = {1, 1, 1};
  for (size_t d = 0; d < dims; ++d) rounded[d] = global[d];
  // Dimension 0: a power of two no larger than the budget nor than its extent's next power of two.
  while (local[0] * 2 <= budget && local[0] < rounded[0]) local[0] *= 2;
  rounded[0] = (rounded[0] + local[0] - 1) / local[0] * local[0];
  budget /= local[0];
  // Dimensions 1 and 2 are not rounded (not every kernel checks them), so they take divisors.
  for (size_t d = 1; d < dims; ++d) {
    while (local[d] * 2 <= budget && rounded[d] % (local[d] * 2) == 0) local[d] *= 2;
    budget /= local[d];
  }
  if (dims == 1) return {cl::NDRange(rounded[0]), cl::NDRange(local[0])};
  if (dims == 2) return {cl::NDRange(rounded[0], rounded[1]), cl::NDRange(local[0], local[1])};
  return {cl::NDRange(rounded[0], rounded[1], rounded[2]), cl::NDRange(local[0], local[1], local[2])};
}

cl::Buffer Context::new_buffer(size_t bytes, const std::string& what) {
  cl::Buffer buffer;
  try {
    buffer = cl::Buffer(context_, CL_MEM_READ_WRITE, bytes);
    if (writes_whole_buffers()) {
      const std::vector<unsigned char> zeros(bytes, 0);
      queue_.enqueueWriteBuffer(buffer, CL_TRUE, 0, bytes, zeros.data());
    }
  } catch (const cl::Error& error) {
    fail_as<DeviceError>("allocating {} ({} bytes) on '{}': {}", what, bytes, info_.name, describe(error));
  }
  return buffer;
}

const cl::Buffer& Context::scratch(size_t bytes) {
  if (bytes <= scratch_bytes_ && scratch_() != nullptr) return scratch_;
  const size_t size = std::max<size_t>(bytes, 1);
  check_allocation(size, fmt::format("the GEMM scratch buffer ({} bytes)", size));
  scratch_ = new_buffer(size, "the GEMM scratch buffer");
  account_allocation(scratch_, size);
  scratch_bytes_ = size;
  return scratch_;
}

void Context::check_allocation(uint64_t bytes, const std::string& what) const {
  const uint64_t total = info_.global_memory_bytes;
  if (total > 0 && *allocated_ + bytes > total)
    fail_as<DeviceError>("{} needs {:.1f} MiB of device memory; {:.1f} MiB are already in use and '{} has {:.1f} MiB in all "
         "(a smaller model, batch or input size would fit)",
         what, double(bytes) / (1 << 20), double(*allocated_) / (1 << 20),
         info_.name + (info_.is_cpu ? "' (a CPU device: the host's memory available when it opened)" : "'"),
         double(total) / (1 << 20));
}

namespace {
struct ReleasedBytes {
  std::shared_ptr<std::atomic<uint64_t>> counter;
  uint64_t bytes;
};
extern "C" void CL_CALLBACK count_release(cl_mem, void* data) {
  auto* released = static_cast<ReleasedBytes*>(data);
  *released->counter -= released->bytes;
  delete released;
}
}  // namespace

void Context::account_allocation(const cl::Buffer& buffer, uint64_t bytes) {
  ++allocation_count_;
  auto* released = new ReleasedBytes{allocated_, bytes};
  if (clSetMemObjectDestructorCallback(buffer(), count_release, released) != CL_SUCCESS) {
    delete released;
    return;  // not counted: the driver cannot tell us when it is freed
  }
  *allocated_ += bytes;
}

cl::Program Context::build(const std::string& name, const std::string& source, const std::string& options) const {
  cl::Program program(context_, source);
  try {
    program.build(std::vector<cl::Device>{info_.device}, options.c_str());
  } catch (const cl::Error& error) {
    std::string log;
    try {
      log = program.getBuildInfo<CL_PROGRAM_BUILD_LOG>(info_.device);
    } catch (const cl::Error&) {
      log = "(the driver returned no build log)";
    }
    if (error.err() == CL_BUILD_PROGRAM_FAILURE || error.err() == CL_INVALID_BUILD_OPTIONS)
      throw KernelBuildError(name, options, log.empty() ? describe(error) : log);
    fail_as<DeviceError>("building OpenCL kernel '{}' (options '{}'): {}\n{}", name, options, describe(error), log);
  }
  return program;
}

const cl::Program& Context::program(const std::string& name, const std::string& options) {
  const auto key = std::make_pair(name, options);
  auto found = programs_.find(key);
  if (found != programs_.end()) return found->second;

  // The prelude comes first; #line makes the compiler's messages point into the file itself.
  std::string text = name == "common" ? "" : kernel_source("common") + "\n#line 1\n";
  text += kernel_source(name);
  return programs_.emplace(key, build(name + ".cl", text, options)).first->second;
}

std::string kernel_source(const std::string& name) {
  // A kernel developer can point MAGICVO_KERNEL_DIR at a folder of .cl files to run edited kernels
  // without rebuilding; the tests use it to check that a broken kernel is caught.
  if (const std::string& directory = runtime_options().kernel_dir; !directory.empty()) {
    const std::string path = directory + "/" + name + ".cl";
    std::ifstream file(path);
    if (!file) fail_as<DeviceError>("cannot read OpenCL kernel file {} (from ${})", path, kKernelDirEnvVariable);
    std::ostringstream text;
    text << file.rdbuf();
    return text.str();
  }
  const auto& sources = embedded_kernel_sources();
  const auto source = sources.find(name);
  if (source == sources.end()) fail_as<DeviceError>("no embedded OpenCL kernel file kernels/{}.cl", name);
  return source->second;
}

cl::Kernel& Context::kernel(const std::string& program_name, const std::string& function,
                            const std::string& options) {
  const std::string key = program_name + '\n' + function + '\n' + options;
  auto found = kernels_.find(key);
  if (found != kernels_.end()) return found->second;
  const cl::Program& built = program(program_name, options);
  try {
    return kernels_.emplace(key, cl::Kernel(built, function.c_str())).first->second;
  } catch (const cl::Error& error) {
    fail_as<DeviceError>("creating kernel '{}' from kernels/{}.cl (options '{}'): {}", function, program_name, options,
         describe(error));
  }
}

}  // namespace magicvo
