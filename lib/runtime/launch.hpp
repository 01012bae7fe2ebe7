#pragma once
// Setting a kernel's arguments and enqueueing it, with errors that name the kernel.
//
// Argument convention shared by every kernel in kernels/: a Tensor argument fills two kernel
// parameters, its buffer and its element offset (`global real* x, const int x_offset`). Sizes and
// indices are passed as int; `as_int` refuses values that do not fit.
#include <algorithm>
#include <climits>
#include <tuple>
#include <type_traits>

#include "core/error.hpp"
#include "runtime/tensor.hpp"

namespace magicvo {

inline int as_int(size_t value) {
  if (value > static_cast<size_t>(INT_MAX)) fail("size {} does not fit a 32-bit kernel index", value);
  return static_cast<int>(value);
}

// Kernels that give each work-item a run of elements take 16 (one float16 or a row's last few:
// activation.cl's bias and activation, conv.cl's padding, im2col and col2im, optim.cl's updates),
// so that PoCL's cost per item is paid once per 16 elements. The work-items for `elements` of them:
inline size_t items_of_16(size_t elements) { return (elements + 15) / 16; }

namespace detail {
// Scalars go in as the kernel's types: int, float, double, ulong, uint.
template <typename Scalar, typename = std::enable_if_t<std::is_arithmetic_v<Scalar>>>
cl_uint set_kernel_arg(cl::Kernel& kernel, cl_uint index, Scalar value) {
  static_assert(std::is_same_v<Scalar, int> || std::is_same_v<Scalar, float> || std::is_same_v<Scalar, double> ||
                    std::is_same_v<Scalar, cl_ulong> || std::is_same_v<Scalar, cl_uint>,
                "kernel scalars are int, float, double, cl_ulong or cl_uint");
  kernel.setArg(index, value);
  return index + 1;
}
// A raw buffer (a kernel's table of offsets, a whole buffer whose offsets come in the table).
inline cl_uint set_kernel_arg(cl::Kernel& kernel, cl_uint index, const cl::Buffer& buffer) {
  kernel.setArg(index, buffer);
  return index + 1;
}
template <typename T>
cl_uint set_kernel_arg(cl::Kernel& kernel, cl_uint index, const Tensor<T>& tensor) {
  kernel.setArg(index, tensor.buffer());
  kernel.setArg(index + 1, static_cast<cl_int>(as_int(tensor.offset())));
  return index + 2;
}
}  // namespace detail

// Sets `args` in order and enqueues `kernel` over `global` work-items in work-groups of exactly
// `local` (a kernel whose result depends on its group's shape: the reductions).
template <typename... Args>
void launch_in_groups(Context& context, cl::Kernel& kernel, const cl::NDRange& global, const cl::NDRange& local,
                      const Args&... args) {
  if (local.dimensions())
    context.check_group_fits(kernel, local[0] * std::max<size_t>(1, local[1]) * std::max<size_t>(1, local[2]));
  try {
    cl_uint index = 0;
    ((index = detail::set_kernel_arg(kernel, index, args)), ...);
    context.queue().enqueueNDRangeKernel(kernel, cl::NullRange, global, local);
  } catch (const cl::Error& error) {
    fail("launching OpenCL kernel '{}' over {} work-items in groups of {}: {}",
         kernel.getInfo<CL_KERNEL_FUNCTION_NAME>(), global[0] * std::max<size_t>(1, global[1]) * std::max<size_t>(1, global[2]),
         local.dimensions() ? local[0] * std::max<size_t>(1, local[1]) * std::max<size_t>(1, local[2]) : 0,
         describe(error));
  }
}

// Sets `args` in order and enqueues `kernel` over (at least) `global` work-items, in work-groups
// chosen by Context::work_shape; the kernel returns early past its dimension-0 extent.
template <typename... Args>
void launch(Context& context, cl::Kernel& kernel, const cl::NDRange& global, const Args&... args) {
  cl::NDRange rounded, local;
  try {
    std::tie(rounded, local) = context.work_shape(kernel, global);
  } catch (const cl::Error& error) {
    fail("querying the work-group limit of OpenCL kernel '{}': {}", kernel.getInfo<CL_KERNEL_FUNCTION_NAME>(),
         describe(error));
  }
  launch_in_groups(context, kernel, rounded, local, args...);
}

}  // namespace magicvo
