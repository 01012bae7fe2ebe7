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

// What went wrong, by kind, for callers that react to it (the Python package's exception classes):
// the message is the same either way.
// A configuration's key: the file and line it was read from (line 0: no line, as for a dict).
class ConfigError : public Error {
 public:
  ConfigError(const std::string& message, std::string file, size_t line, std::string key)
      : Error(message), file_(std::move(file)), line_(line), key_(std::move(key)) {}
  const std::string& file() const { return file_; }
  size_t line() const { return line_; }
  const std::string& key() const { return key_; }  // "model.lstm_hidden"; empty for the file as a whole

 private:
  std::string file_;
  size_t line_;
  std::string key_;
};
// A dataset, its frames, poses, times or calibration, or footage to predict.
class DataError : public Error {
 public:
  using Error::Error;
};
// The OpenCL platform, the device, its limits, its memory or a kernel.
class DeviceError : public Error {
 public:
  using Error::Error;
};
// A checkpoint file: missing, not one, of another version, or not matching the model.
class CheckpointError : public Error {
 public:
  using Error::Error;
};

// Raised when a device kernel fails to compile; carries what a user needs to fix it.
class KernelBuildError : public DeviceError {
 public:
  KernelBuildError(std::string kernel, std::string options, std::string log)
      : DeviceError(fmt::format("OpenCL kernel '{}' failed to build (options: '{}'). Build log:\n{}", kernel, options,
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
// The same, raising one of the kinds above.
template <typename Kind, typename... Args>
[[noreturn]] void fail_as(fmt::format_string<Args...> format, Args&&... args) {
  throw Kind(fmt::format(format, std::forward<Args>(args)...));
}

// Runs `work`, raising any plain Error it throws as `Kind` (same message); the kinds above pass
// as they are. For the boundary of a part whose every failure is of one kind, such as reading a
// checkpoint, where the file readers below it raise plain errors.
template <typename Kind, typename Work>
auto as_error_kind(Work&& work) -> decltype(work()) {
  try {
    return work();
  } catch (const ConfigError&) {
    throw;
  } catch (const DataError&) {
    throw;
  } catch (const DeviceError&) {
    throw;
  } catch (const CheckpointError&) {
    throw;
  } catch (const Error& error) {
    throw Kind(error.what());
  }
}

// The symbolic name of an OpenCL status code ("CL_OUT_OF_RESOURCES"), or "CL error N".
std::string opencl_status_name(int status);

// A std::filesystem error said as this project says errors, the path first: "out/run: cannot
// create directories: Not a directory" (the library's own words are "filesystem error: cannot
// create directories: Not a directory [out/run]"), for an error nobody caught nearer its cause.
std::string describe(const std::filesystem::filesystem_error& error);

}  // namespace magicvo
