#include "trainers/open_model.hpp"

#include <type_traits>

#include "blas/gemm.hpp"
#include "core/error.hpp"

namespace magicvo {

template <typename T>
OpenModel<T> open_model(const std::string& device, const Config& config, GemmChoice gemm) {
  OpenModel<T> opened;
  opened.context = std::make_unique<Context>(Context::open(device));
  Context& context = *opened.context;
  GemmBackend backend = config.gemm_backend;
  if (gemm == GemmChoice::kClblast) backend = GemmBackend::kClblast;
  if (gemm == GemmChoice::kTrained && backend == GemmBackend::kHost && !context.info().is_cpu) backend = GemmBackend::kAuto;
  set_gemm_backend(context, backend);
  if (std::is_same_v<T, double> && !context.has_fp64())
    fail("train.precision: double: {} lacks cl_khr_fp64 (train in float on it)", context.info().name);
  opened.model = std::make_unique<MagicVO<T>>(context, config.model);
  opened.model->init_default(config.seed);
  return opened;
}

template OpenModel<float> open_model<float>(const std::string&, const Config&, GemmChoice);
template OpenModel<double> open_model<double>(const std::string&, const Config&, GemmChoice);

}  // namespace magicvo
