#pragma once
// One exception type for everything the library reports: OpenCL, CLBlast, HDF5, files, bad input.
// The message always names what failed (the call, the kernel, the file and line); the command-line
// front end prints it and exits non-zero.
#include <filesystem>
#include <stdexcept>
#include <string>

#include <fmt/format.h>

namespace magicvo {

class Error : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

// Raised when a device kernel fails to compile; carries what a user needs to fix it.
class KernelBuildError : public Error {
 public:
  KernelBuildError(std::string kernel, std::string options, std::string log)
      : Error(fmt::format("OpenCL kernel '{}' failed to build (options: '{}'). Build log:\n{}", kernel, options,
                          log)),
        kernel_(std::move(kernel)),
        options_(std::move(options)),
        log_(std::move(log)) {}
  const std::string& kernel() const { return kernel_; }
  const std::string& options() const { return options_; }
  const std::string& build_log() const { return log_; }

 private:
  std::string kernel_, options_, log_;
};

template <typename... Args>
[[noreturn]] void fail(fmt::format_string<Args...> format, Args&&... args) {
  throw Error(fmt::format(format, std::forward<Args>(args)...));
}

// The symbolic name of an OpenCL status code ("CL_OUT_OF_RESOURCES"), or "CL error N".
std::string opencl_status_name(int status);

// A std::filesystem error said as this project says errors, the path first: "out/run: cannot
// create directories: Not a directory" (the library's own words are "filesystem error: cannot
// create directories: Not a directory [out/run]"), for an error nobody caught nearer its cause.
std::string describe(const std::filesystem::filesystem_error& error);

}  // namespace magicvo
