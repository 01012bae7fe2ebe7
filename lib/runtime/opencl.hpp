#pragma once
// The one place that includes the OpenCL C++ bindings, with the settings the whole project uses
// (OpenCL 1.2 API, exceptions on: every failed call throws cl::Error naming the call).
#ifndef CL_HPP_TARGET_OPENCL_VERSION
#define CL_HPP_TARGET_OPENCL_VERSION 120
#define CL_HPP_MINIMUM_OPENCL_VERSION 120
#define CL_HPP_ENABLE_EXCEPTIONS
#endif
#include <CL/opencl.hpp>

#include <string>

namespace magicvo {
// "clCreateBuffer failed: CL_OUT_OF_RESOURCES (-5)", for messages built from a cl::Error.
std::string describe(const cl::Error& error);
}  // namespace magicvo
