// GEMM's dispatch (gemm, gemm_strided_batched): the operands checked, then the host backend
// (host_gemm.cpp), the skinny kernel, or CLBlast with the parameters chosen for the shape
// (clblast_parameters.cpp); and the backend a context runs.
#include "blas/gemm.hpp"

#include <clblast.h>

#include <string>
#include <type_traits>

#include "blas/gemm_backends.hpp"
#include "core/error.hpp"
#include "core/runtime_options.hpp"
#include "runtime/launch.hpp"

namespace magicvo {


std::string clblast_status_name(int status) {
  using clblast::StatusCode;
  switch (static_cast<StatusCode>(status)) {
#define MAGICVO_CLBLAST_STATUS(name) \
  case StatusCode::name:             \
    return #name;
    MAGICVO_CLBLAST_STATUS(kSuccess)
    MAGICVO_CLBLAST_STATUS(kOpenCLCompilerNotAvailable)
    MAGICVO_CLBLAST_STATUS(kTempBufferAllocFailure)
    MAGICVO_CLBLAST_STATUS(kOpenCLOutOfResources)
    MAGICVO_CLBLAST_STATUS(kOpenCLOutOfHostMemory)
    MAGICVO_CLBLAST_STATUS(kOpenCLBuildProgramFailure)
    MAGICVO_CLBLAST_STATUS(kInvalidValue)
    MAGICVO_CLBLAST_STATUS(kInvalidCommandQueue)
    MAGICVO_CLBLAST_STATUS(kInvalidMemObject)
    MAGICVO_CLBLAST_STATUS(kInvalidBinary)
    MAGICVO_CLBLAST_STATUS(kInvalidBuildOptions)
    MAGICVO_CLBLAST_STATUS(kInvalidProgram)
    MAGICVO_CLBLAST_STATUS(kInvalidProgramExecutable)
    MAGICVO_CLBLAST_STATUS(kInvalidKernelName)
    MAGICVO_CLBLAST_STATUS(kInvalidKernelDefinition)
    MAGICVO_CLBLAST_STATUS(kInvalidKernel)
    MAGICVO_CLBLAST_STATUS(kInvalidArgIndex)
    MAGICVO_CLBLAST_STATUS(kInvalidArgValue)
    MAGICVO_CLBLAST_STATUS(kInvalidArgSize)
    MAGICVO_CLBLAST_STATUS(kInvalidKernelArgs)
    MAGICVO_CLBLAST_STATUS(kInvalidLocalNumDimensions)
    MAGICVO_CLBLAST_STATUS(kInvalidLocalThreadsTotal)
    MAGICVO_CLBLAST_STATUS(kInvalidLocalThreadsDim)
    MAGICVO_CLBLAST_STATUS(kInvalidGlobalOffset)
    MAGICVO_CLBLAST_STATUS(kInvalidEventWaitList)
    MAGICVO_CLBLAST_STATUS(kInvalidEvent)
    MAGICVO_CLBLAST_STATUS(kInvalidOperation)
    MAGICVO_CLBLAST_STATUS(kInvalidBufferSize)
    MAGICVO_CLBLAST_STATUS(kInvalidGlobalWorkSize)
    MAGICVO_CLBLAST_STATUS(kNotImplemented)
    MAGICVO_CLBLAST_STATUS(kInvalidMatrixA)
    MAGICVO_CLBLAST_STATUS(kInvalidMatrixB)
    MAGICVO_CLBLAST_STATUS(kInvalidMatrixC)
    MAGICVO_CLBLAST_STATUS(kInvalidVectorX)
    MAGICVO_CLBLAST_STATUS(kInvalidVectorY)
    MAGICVO_CLBLAST_STATUS(kInvalidDimension)
    MAGICVO_CLBLAST_STATUS(kInvalidLeadDimA)
    MAGICVO_CLBLAST_STATUS(kInvalidLeadDimB)
    MAGICVO_CLBLAST_STATUS(kInvalidLeadDimC)
    MAGICVO_CLBLAST_STATUS(kInvalidIncrementX)
    MAGICVO_CLBLAST_STATUS(kInvalidIncrementY)
    MAGICVO_CLBLAST_STATUS(kInsufficientMemoryA)
    MAGICVO_CLBLAST_STATUS(kInsufficientMemoryB)
    MAGICVO_CLBLAST_STATUS(kInsufficientMemoryC)
    MAGICVO_CLBLAST_STATUS(kInsufficientMemoryX)
    MAGICVO_CLBLAST_STATUS(kInsufficientMemoryY)
    MAGICVO_CLBLAST_STATUS(kInsufficientMemoryTemp)
    MAGICVO_CLBLAST_STATUS(kInvalidBatchCount)
    MAGICVO_CLBLAST_STATUS(kInvalidOverrideKernel)
    MAGICVO_CLBLAST_STATUS(kMissingOverrideParameter)
    MAGICVO_CLBLAST_STATUS(kInvalidLocalMemUsage)
    MAGICVO_CLBLAST_STATUS(kNoHalfPrecision)
    MAGICVO_CLBLAST_STATUS(kNoDoublePrecision)
    MAGICVO_CLBLAST_STATUS(kInvalidVectorScalar)
    MAGICVO_CLBLAST_STATUS(kInsufficientMemoryScalar)
    MAGICVO_CLBLAST_STATUS(kDatabaseError)
    MAGICVO_CLBLAST_STATUS(kUnknownError)
    MAGICVO_CLBLAST_STATUS(kUnexpectedError)
#undef MAGICVO_CLBLAST_STATUS
  }
  return "status " + std::to_string(status);
}

namespace {

// Elements a row-major matrix of `rows`×`cols` with leading dimension `ld` spans.
size_t matrix_extent(size_t rows, size_t cols, size_t ld) { return rows == 0 ? 0 : (rows - 1) * ld + cols; }

template <typename T>
void check_operand(const char* routine, const char* which, const Tensor<T>& tensor, size_t rows, size_t cols,
                   size_t ld, size_t stride, size_t batch) {
  if (tensor.empty()) fail("{}: matrix {} is an empty tensor", routine, which);
  if (ld < cols) fail("{}: leading dimension of {} is {}, less than its {} columns", routine, which, ld, cols);
  const size_t needed = (batch - 1) * stride + matrix_extent(rows, cols, ld);
  if (needed > tensor.numel())
    fail("{}: matrix {} ({}×{}, ld {}, batch {}, stride {}) needs {} elements, tensor {} has {}", routine, which, rows,
         cols, ld, batch, stride, needed, shape_string(tensor.shape()), tensor.numel());
}

clblast::Transpose to_clblast(Transpose t) { return t == Transpose::kYes ? clblast::Transpose::kYes : clblast::Transpose::kNo; }

template <typename T>
const char* routine_name(bool batched) {
  if (std::is_same_v<T, double>) return batched ? "CLBlast DgemmStridedBatched" : "CLBlast Dgemm";
  return batched ? "CLBlast SgemmStridedBatched" : "CLBlast Sgemm";
}

}  // namespace

void set_gemm_backend(Context& context, GemmBackend backend) {
  if (backend == GemmBackend::kHost && !context.info().is_cpu)
    fail("gemm.backend: host needs a CPU OpenCL device ('{}' is not one): its buffers are mapped into host memory",
         context.info().name);
  context.set_gemm_backend_setting(backend);
}

std::string gemm_description(Context& context) {
  const GemmBackend backend = gemm_backend(context);
  return fmt::format("{} ({})", name_of(backend),
                     backend == GemmBackend::kHost ? host_code_paths() : gemm_tuning_name(gemm_tuning(context)));
}

GemmBackend gemm_backend(Context& context) {
  GemmBackend chosen = context.gemm_backend_setting();
  if (const std::string& forced = runtime_options().gemm_backend; !forced.empty())
    chosen = parse_enum<GemmBackend>(forced, "MAGICVO_GEMM_BACKEND");
  if (chosen == GemmBackend::kAuto) chosen = context.info().is_cpu ? GemmBackend::kHost : GemmBackend::kClblast;
  if (chosen == GemmBackend::kHost && !context.info().is_cpu)
    fail("MAGICVO_GEMM_BACKEND=host needs a CPU OpenCL device ('{}' is not one)", context.info().name);
  return chosen;
}

using blas_detail::host_gemm;
using blas_detail::Skinny;
using blas_detail::skinny_form;
using blas_detail::select_for;

constexpr size_t kSkinnyGroup = 8;  // items per column of kernels/skinny.cl (1, 8 and 64 measured on PoCL: 8 best)

template <typename T>
void skinny_gemm_nt(size_t m, size_t n, size_t k, T alpha, const Tensor<T>& a, size_t lda, const Tensor<T>& b,
                    size_t ldb, T beta, Tensor<T>& c, size_t ldc) {
  Context& context = c.context();
  const size_t group = context.reduction_group(kSkinnyGroup);
  const std::string options = precision_options<T>() + " -DROWS=" + std::to_string(m) + " -DSKINNY_GROUP=" +
                              std::to_string(group) + context.item_walk_option();
  launch_in_groups(context, context.kernel("skinny", "skinny_nt", options), cl::NDRange(n * group), cl::NDRange(group),
                   as_int(n), as_int(k), alpha, beta, a, as_int(lda), b, as_int(ldb), c, as_int(ldc));
}

template <typename T>
void gemm_strided_batched(Transpose transpose_a, Transpose transpose_b, size_t m, size_t n, size_t k, T alpha,
                          const Tensor<T>& a, size_t lda, size_t stride_a, const Tensor<T>& b, size_t ldb,
                          size_t stride_b, T beta, Tensor<T>& c, size_t ldc, size_t stride_c, size_t batch) {
  const bool batched = batch != 1;
  const char* routine = routine_name<T>(batched);
  if (m == 0 || n == 0 || batch == 0) return;
  if (k == 0) fail("{}: k = 0 (an empty inner dimension) is not supported", routine);
  const bool ta = transpose_a == Transpose::kYes, tb = transpose_b == Transpose::kYes;
  check_operand(routine, "A", a, ta ? k : m, ta ? m : k, lda, stride_a, batch);
  check_operand(routine, "B", b, tb ? n : k, tb ? k : n, ldb, stride_b, batch);
  check_operand(routine, "C", c, m, n, ldc, stride_c, batch);
  Context& context = c.context();
  if (gemm_backend(context) == GemmBackend::kHost) {
    host_gemm(ta, tb, m, n, k, alpha, a, lda, stride_a, (batch - 1) * stride_a + matrix_extent(ta ? k : m, ta ? m : k, lda),
              b, ldb, stride_b, (batch - 1) * stride_b + matrix_extent(tb ? n : k, tb ? k : n, ldb), beta, c, ldc,
              stride_c, (batch - 1) * stride_c + matrix_extent(m, n, ldc), batch);
    return;
  }
  if (skinny_form(ta, tb, m, n, k, batch, sizeof(T)) == Skinny::kNt) return skinny_gemm_nt(m, n, k, alpha, a, lda, b, ldb, beta, c, ldc);
  select_for(context, GemmShape{ta, tb, m, n, k, batch, std::is_same_v<T, double>});  // the parameters it runs
  cl_command_queue queue = context.queue()();
  clblast::StatusCode status;
  if (batched) {
    status = clblast::GemmStridedBatched<T>(clblast::Layout::kRowMajor, to_clblast(transpose_a),
                                            to_clblast(transpose_b), m, n, k, alpha, a.buffer()(), a.offset(), lda,
                                            stride_a, b.buffer()(), b.offset(), ldb, stride_b, beta, c.buffer()(),
                                            c.offset(), ldc, stride_c, batch, &queue, nullptr);
  } else {
    // CLBlast's temporary (padded and transposed operands) in the context's scratch buffer, not a
    // buffer of its own per call.
    size_t temp_bytes = 0;
    status = clblast::GemmTempBufferSize<T>(clblast::Layout::kRowMajor, to_clblast(transpose_a),
                                            to_clblast(transpose_b), m, n, k, a.offset(), lda, b.offset(), ldb,
                                            c.offset(), ldc, &queue, temp_bytes);
    if (status == clblast::StatusCode::kSuccess)
      status = clblast::Gemm<T>(clblast::Layout::kRowMajor, to_clblast(transpose_a), to_clblast(transpose_b), m, n, k,
                                alpha, a.buffer()(), a.offset(), lda, b.buffer()(), b.offset(), ldb, beta,
                                c.buffer()(), c.offset(), ldc, &queue, nullptr,
                                temp_bytes > 0 ? context.scratch(temp_bytes)() : nullptr);
  }
  if (status != clblast::StatusCode::kSuccess)
    fail("{} (m={}, n={}, k={}, transA={}, transB={}, batch={}) on '{}' failed: {} ({})", routine, m, n, k, ta, tb,
         batch, context.info().name, clblast_status_name(static_cast<int>(status)), static_cast<int>(status));
}

template <typename T>
void gemm(Transpose transpose_a, Transpose transpose_b, size_t m, size_t n, size_t k, T alpha, const Tensor<T>& a,
          size_t lda, const Tensor<T>& b, size_t ldb, T beta, Tensor<T>& c, size_t ldc) {
  gemm_strided_batched(transpose_a, transpose_b, m, n, k, alpha, a, lda, 0, b, ldb, 0, beta, c, ldc, 0, 1);
}

#define MAGICVO_INSTANTIATE_GEMM(T)                                                                                 \
  template void gemm<T>(Transpose, Transpose, size_t, size_t, size_t, T, const Tensor<T>&, size_t, const Tensor<T>&, \
                        size_t, T, Tensor<T>&, size_t);                                                              \
  template void gemm_strided_batched<T>(Transpose, Transpose, size_t, size_t, size_t, T, const Tensor<T>&, size_t,   \
                                        size_t, const Tensor<T>&, size_t, size_t, T, Tensor<T>&, size_t, size_t,     \
                                        size_t);
MAGICVO_INSTANTIATE_GEMM(float)
MAGICVO_INSTANTIATE_GEMM(double)
#undef MAGICVO_INSTANTIATE_GEMM

}  // namespace magicvo
