#pragma once
// An OpenCL device opened for work: context, in-order queue, and the in-memory cache of compiled
// programs (one build per program name and option set, per context). PoCL keeps its own on-disk
// cache of compiled binaries underneath; we do not add a second one.
#include <atomic>
#include <map>
#include <memory>
#include <mutex>
#include <string>
#include <type_traits>
#include <typeindex>
#include <utility>

#include "runtime/device.hpp"
#include "runtime/opencl.hpp"
#include "core/enum_names.hpp"
#include "runtime/profile.hpp"

namespace magicvo {

// Which GEMM a context uses (lib/blas/gemm.hpp decides what kAuto means).
enum class GemmBackend { kAuto, kClblast, kHost };
inline constexpr EnumNames<GemmBackend, 3> kGemmBackendNames{
    {{GemmBackend::kAuto, "auto"}, {GemmBackend::kClblast, "clblast"}, {GemmBackend::kHost, "host"}}};
constexpr const auto& enum_names(GemmBackend) { return kGemmBackendNames; }

class Context {
 public:
  explicit Context(const DeviceEntry& device);
  // Opens the device chosen by `spec` (see choose_device; empty: $MAGICVO_DEVICE, then the default).
  static Context open(const std::string& spec = "");

  Context(const Context&) = delete;
  Context& operator=(const Context&) = delete;
  Context(Context&&) = default;  // the moved-from object holds no queue and tears nothing down
  Context& operator=(Context&&) = delete;
  // The teardown order is fixed: the queue is drained first (PoCL compiles a kernel on its worker
  // thread at its first launch; releasing the program, or exiting, while that runs crashed in LLVM),
  // then kernels, programs, queue and context are released, and with the last open Context,
  // CLBlast's program cache, before the process's static destructors unload the driver.
  ~Context();

  const DeviceEntry& info() const { return info_; }
  const cl::Device& device() const { return info_.device; }
  const cl::Context& cl_context() const { return context_; }
  cl::CommandQueue& queue() { return queue_; }
  bool has_fp64() const { return info_.fp64; }
  // Whether host writes must cover whole buffers: on Oclgrind, whose uninitialised-value check
  // (21.10) keeps one shadow per buffer slot and replaces it at each host write by one of the
  // write's size. So a write to part of a buffer leaves the rest, and the part, marked
  // uninitialised (Tensor::upload), and a new buffer given a released one's slot keeps the old,
  // smaller shadow until a host write covers it all (new_buffer). docs/testing.md has both.
  bool writes_whole_buffers() const { return info_.platform_name.find("Oclgrind") != std::string::npos; }
  // A new device buffer of `bytes` (`what` names it in errors), zeroed: by a host write of all of it
  // where writes_whole_buffers() (see there), else not at all (Tensor zeroes its own with a kernel).
  cl::Buffer new_buffer(size_t bytes, const std::string& what);
  void finish() { queue_.finish(); }

  // The program built from the embedded kernels/<name>.cl with `options`, built on first use.
  // The common prelude (kernels/common.cl) is prepended to every program.
  const cl::Program& program(const std::string& name, const std::string& options = "");
  // A kernel object for `function` of that program; cached, so its arguments are set before each launch.
  cl::Kernel& kernel(const std::string& program_name, const std::string& function, const std::string& options = "");

  // The work-group shape for `kernel` over `global` work-items, and the global range rounded up to
  // it (every kernel returns early past its dimension-0 extent). Chosen from the device's limit and
  // the compiled kernel's (CL_KERNEL_WORK_GROUP_SIZE, cached per kernel): dimension 0 takes the
  // largest power of two up to kPreferredGroup, the kernel's limit and its extent (rounded up to a
  // power of two); dimensions 1 and 2 take powers of two that divide their extents, up to what is
  // left. No kernel relies on a size that a device might not offer.
  static constexpr size_t kPreferredGroup = 256;
  std::pair<cl::NDRange, cl::NDRange> work_shape(const cl::Kernel& kernel, const cl::NDRange& global);
  // Fails, naming the kernel and both figures, where work-groups of `items` (a fixed-shape
  // reduction's) are over the compiled kernel's limit (CL_KERNEL_WORK_GROUP_SIZE, and the device's)
  // or its local memory over the device's (CL_KERNEL_LOCAL_MEM_SIZE against CL_DEVICE_LOCAL_MEM_SIZE).
  void check_group_fits(const cl::Kernel& kernel, size_t items);

  // The build option that picks how a streaming kernel's items walk their share of a long vector
  // (kernels/reduce.cl, kernels/skinny.cl) and their trees (kernels/common.cl's tree_sum):
  // " -DITEM_CONTIGUOUS" on a CPU device, where one thread
  // runs a group's items one after another and contiguous runs stream at the memory's speed;
  // nothing elsewhere, where neighbouring items read neighbouring vectors (coalesced loads).
  const char* item_walk_option() const { return info_.is_cpu ? " -DITEM_CONTIGUOUS" : ""; }

  // The work-group size of a fixed-shape tree reduction: the largest power of two no larger than
  // `preferred` nor the device's limit. Fixed per device, so its summation order, and the bits it
  // gives, are too; a device with small work-groups (64 on some GPUs) gets a smaller tree.
  size_t reduction_group(size_t preferred) const;

  // Per-stage timing (runtime/profile.hpp), off unless a benchmark turns it on.
  StageProfile& profile() { return profile_; }

  GemmBackend gemm_backend_setting() const { return gemm_backend_; }
  void set_gemm_backend_setting(GemmBackend backend) { gemm_backend_ = backend; }

  // Device memory held by this context's tensors, in bytes. A tensor that would take it past the
  // device's global memory is refused before the allocation, naming the sizes (PoCL aborts the
  // process on an allocation it cannot back).
  uint64_t allocated_bytes() const { return *allocated_; }
  // A device buffer of at least `bytes`, kept and grown only when a larger one is asked for: the
  // temporary of CLBlast's GEMM, sized by GemmTempBufferSize, so that GEMMs allocate nothing once
  // the largest has run. One user at a time (the in-order queue orders its uses).
  const cl::Buffer& scratch(size_t bytes);
  size_t scratch_bytes() const { return scratch_bytes_; }

  // Buffers this context has allocated so far (a training step after the first allocates none).
  uint64_t allocation_count() const { return allocation_count_; }
  // Counts `bytes` against the device's memory until `buffer` is released.
  void account_allocation(const cl::Buffer& buffer, uint64_t bytes);
  // Throws when `bytes` more would not fit; `what` names the allocation.
  void check_allocation(uint64_t bytes, const std::string& what) const;

  // The object of type State that a layer above keeps for this context (the host GEMM's thread
  // pool, lib/blas/host_gemm.cpp): made by `make()` (a unique_ptr<State>) on first use, destroyed
  // with the context before its queue is drained. One per context, not one per process.
  template <typename State, typename Make>
  State& attached(Make&& make) {
    std::lock_guard<std::mutex> lock(*attached_mutex_);
    std::shared_ptr<void>& slot = attached_[std::type_index(typeid(State))];
    if (!slot) slot = std::shared_ptr<State>(make());
    return *static_cast<State*>(slot.get());
  }

  // Builds `source` without caching; a failure raises KernelBuildError with `name`, the options and the log.
  cl::Program build(const std::string& name, const std::string& source, const std::string& options) const;

 private:
  size_t kernel_group_limit(const cl::Kernel& kernel);  // the smaller of the kernel's and the device's, cached
  DeviceEntry info_;
  cl::Context context_;
  cl::CommandQueue queue_;
  std::map<std::pair<std::string, std::string>, cl::Program> programs_;
  std::map<std::string, cl::Kernel> kernels_;
  std::map<cl_kernel, size_t> kernel_group_limits_;
  GemmBackend gemm_backend_ = GemmBackend::kAuto;
  StageProfile profile_;
  uint64_t allocation_count_ = 0;
  cl::Buffer scratch_;
  size_t scratch_bytes_ = 0;
  std::map<std::type_index, std::shared_ptr<void>> attached_;
  std::unique_ptr<std::mutex> attached_mutex_ = std::make_unique<std::mutex>();
  // Shared with the buffers' release callbacks, which may run after the Context is gone.
  std::shared_ptr<std::atomic<uint64_t>> allocated_ = std::make_shared<std::atomic<uint64_t>>(0);
};

// The source of kernels/<name>.cl: the embedded copy, or <dir>/<name>.cl when $MAGICVO_KERNEL_DIR is set.
inline constexpr const char* kKernelDirEnvVariable = "MAGICVO_KERNEL_DIR";
std::string kernel_source(const std::string& name);

// The -D options that instantiate a kernel file for float or double ("real" in the .cl sources).
template <typename T>
std::string precision_options() {
  static_assert(std::is_same_v<T, float> || std::is_same_v<T, double>, "kernels exist for float and double");
  return std::is_same_v<T, double> ? "-DREAL=double -DREAL_IS_DOUBLE=1" : "-DREAL=float";
}

}  // namespace magicvo
