#include "core/runtime_options.hpp"

#include <algorithm>
#include <cstdlib>

namespace magicvo {

namespace {

std::string variable(const char* name) {
  const char* value = std::getenv(name);
  return value ? std::string(value) : std::string();
}

RuntimeOptions from_environment() {
  RuntimeOptions o;
  o.device = variable("MAGICVO_DEVICE");
  o.kernel_dir = variable("MAGICVO_KERNEL_DIR");
  o.gemm_backend = variable("MAGICVO_GEMM_BACKEND");
  o.gemm_defaults = variable("MAGICVO_GEMM_DEFAULTS") == "1";
  o.gemm_tuning_file = variable("MAGICVO_GEMM_TUNING_FILE");
  if (o.gemm_tuning_file.empty()) {
    const std::string cache = variable("XDG_CACHE_HOME"), home = variable("HOME");
    o.gemm_tuning_file = !cache.empty()  ? cache + "/magicvo/gemm-tuning.json"
                         : !home.empty() ? home + "/.cache/magicvo/gemm-tuning.json"
                                         : ".magicvo-gemm-tuning.json";
  }
  o.skinny_gemm = variable("MAGICVO_SKINNY_GEMM") != "0";
  o.host_isa = variable("MAGICVO_HOST_ISA");
  o.conv_algorithm = variable("MAGICVO_CONV_ALGORITHM");
  // OpenBLAS's own variable, read as OpenBLAS reads it: a positive number, else the default.
  o.host_gemm_threads = std::max(0, std::atoi(variable("OPENBLAS_NUM_THREADS").c_str()));
  return o;
}

RuntimeOptions& current() {
  static RuntimeOptions options = from_environment();
  return options;
}

}  // namespace

const std::vector<RuntimeVariable>& runtime_variables() {
  static const std::vector<RuntimeVariable> table = {
      {"MAGICVO_DEVICE", "the OpenCL device when no --device is given: P:D or part of its name"},
      {"MAGICVO_KERNEL_DIR", "a folder of kernels/*.cl read instead of the embedded kernels (edit a kernel without a rebuild)"},
      {"MAGICVO_GEMM_BACKEND", "auto, host or clblast: the GEMM backend over the configuration's gemm.backend"},
      {"MAGICVO_GEMM_DEFAULTS", "1: CLBlast's database parameters, none pinned for PoCL and no tuned ones"},
      {"MAGICVO_GEMM_TUNING_FILE", "the tuning file of magicvo tune (default $XDG_CACHE_HOME/magicvo/gemm-tuning.json, else ~/.cache/magicvo/gemm-tuning.json)"},
      {"MAGICVO_SKINNY_GEMM", "0: no skinny products; the host BLAS or CLBlast computes those GEMMs"},
      {"MAGICVO_HOST_ISA", "avx512, avx2 or none: the host skinny products' instruction set, at most the CPU's"},
      {"MAGICVO_CONV_ALGORITHM", "one convolution algorithm for every layer, or auto (per layer)"},
      {"OPENBLAS_NUM_THREADS", "the host GEMM's threads (default: the CPU device's compute units)"},
  };
  return table;
}

const RuntimeOptions& runtime_options() { return current(); }

ScopedRuntimeOptions::ScopedRuntimeOptions(const RuntimeOptions& options) : saved_(current()) { current() = options; }
ScopedRuntimeOptions::~ScopedRuntimeOptions() { current() = saved_; }

}  // namespace magicvo
