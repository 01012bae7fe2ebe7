#pragma once
// A model on a device: what training, evaluation, predict, the public API and the benchmarks open
// first, in one place: the device, its GEMM backend, and the configured network on it.
#include <memory>
#include <string>

#include "model/magicvo.hpp"
#include "runtime/context.hpp"
#include "trainers/config.hpp"

namespace magicvo {

template <typename T>
struct OpenModel {
  std::unique_ptr<Context> context;  // on the heap: the model and every tensor keep a reference to it
  std::unique_ptr<MagicVO<T>> model;
};

// Which GEMM backend the model runs with.
enum class GemmChoice {
  kConfigured,  // gemm.backend as written: a run's own configuration ("host" on a GPU is an error)
  kTrained,     // as configured, but a run trained on the host GEMM runs with auto on a device that
                // is not a CPU: the backend is not part of the model (eval, predict, the API)
  kClblast,     // CLBlast whatever the configuration says (tune: its parameters are CLBlast's)
};

// Opens `device` (a P:D index, part of a name, or empty: $MAGICVO_DEVICE, else the first GPU, else
// the first device), sets the GEMM backend there, and builds config.model on it, initialised from
// config.seed. A double model needs a device with cl_khr_fp64.
template <typename T>
OpenModel<T> open_model(const std::string& device, const Config& config, GemmChoice gemm);

}  // namespace magicvo
