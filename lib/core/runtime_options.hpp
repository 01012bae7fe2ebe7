#pragma once
// The process's runtime options: what a user sets from the environment, one table of variables
// (runtime_variables(), documented in docs/environment.md). The environment is read once, at the
// first use, here and nowhere else in the library (a test checks that); the layers read these
// options. Tests set options (ScopedRuntimeOptions), not variables. The MPI launcher's own
// variables (lib/dist/communicator.cpp) are the launcher's, not options.
#include <string>
#include <vector>

namespace magicvo {

struct RuntimeOptions {
  std::string device;            // MAGICVO_DEVICE: the device when no --device is given
  std::string kernel_dir;        // MAGICVO_KERNEL_DIR: read kernels/*.cl from here, not the embedded ones
  std::string gemm_backend;      // MAGICVO_GEMM_BACKEND: auto, host or clblast over gemm.backend; empty: the configuration's
  bool gemm_defaults = false;    // MAGICVO_GEMM_DEFAULTS=1: CLBlast's database parameters, nothing pinned or tuned
  std::string gemm_tuning_file;  // MAGICVO_GEMM_TUNING_FILE, else $XDG_CACHE_HOME/magicvo/..., else ~/.cache/magicvo/...
  bool skinny_gemm = true;       // MAGICVO_SKINNY_GEMM=0: no skinny products (OpenBLAS or CLBlast compute them)
  std::string host_isa;          // MAGICVO_HOST_ISA: avx512, avx2 or none for the host skinny products; empty: the CPU's best
  std::string conv_algorithm;    // MAGICVO_CONV_ALGORITHM: one algorithm for every convolution; empty or auto: per layer
  int host_gemm_threads = 0;     // OPENBLAS_NUM_THREADS: the host GEMM's threads; 0: the CPU device's compute units
};

// One row per variable: its name and what it sets.
struct RuntimeVariable {
  const char* name;
  const char* meaning;
};
const std::vector<RuntimeVariable>& runtime_variables();

// The options in force: from the environment at the first call, or a test's.
const RuntimeOptions& runtime_options();

// Options in force until the scope ends, for tests. What is read once at first use (the host ISA,
// the convolution algorithm, the host GEMM's threads, the skinny products' switch) keeps its
// first value; the device, kernel folder, GEMM backend, defaults and tuning file follow.
class ScopedRuntimeOptions {
 public:
  explicit ScopedRuntimeOptions(const RuntimeOptions& options);
  ~ScopedRuntimeOptions();
  ScopedRuntimeOptions(const ScopedRuntimeOptions&) = delete;
  ScopedRuntimeOptions& operator=(const ScopedRuntimeOptions&) = delete;

 private:
  RuntimeOptions saved_;
};

}  // namespace magicvo
