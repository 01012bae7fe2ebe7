#pragma once
// General matrix multiply, row-major:  C = alpha * op(A) * op(B) + beta * C, with op(A) m×k,
// op(B) k×n and C m×n. Each matrix is a tensor (its offset is where the matrix starts) and a
// leading dimension (the distance in elements between rows as stored).
//
// Two backends (GemmBackend). CLBlast runs on every device. On a CPU device the host's optimised
// BLAS (OpenBLAS) is faster several times over: the operands are mapped (on a CPU device that is
// the memory itself, no copy), the product runs on the same cores PoCL would use, at a fixed
// thread count so the results repeat bit for bit; the precedent is Caffe's OpenCL branch.
// Every failure becomes an Error naming the routine and the status.
#include <cstddef>

#include "runtime/tensor.hpp"

namespace magicvo {

enum class Transpose { kNo, kYes };

template <typename T>
void gemm(Transpose transpose_a, Transpose transpose_b, size_t m, size_t n, size_t k, T alpha, const Tensor<T>& a,
          size_t lda, const Tensor<T>& b, size_t ldb, T beta, Tensor<T>& c, size_t ldc);

// `batch` independent products; matrix i of A starts i*stride_a elements after A's first, and so on.
template <typename T>
void gemm_strided_batched(Transpose transpose_a, Transpose transpose_b, size_t m, size_t n, size_t k, T alpha,
                          const Tensor<T>& a, size_t lda, size_t stride_a, const Tensor<T>& b, size_t ldb,
                          size_t stride_b, T beta, Tensor<T>& c, size_t ldc, size_t stride_c, size_t batch);

// auto: host on CPU devices, CLBlast elsewhere. Set per context (gemm.backend in a config);
// $MAGICVO_GEMM_BACKEND, when set, overrides it (the tests run under both backends with it).
void set_gemm_backend(Context& context, GemmBackend backend);
// The backend GEMMs on `context` use: never kAuto.
GemmBackend gemm_backend(Context& context);

// The host GEMM's code paths on this CPU, as a user or a CI log needs them to say which ran:
// "OpenBLAS 0.3.21 ... (Haswell kernels), skinny products avx2" ($OPENBLAS_CORETYPE and
// $MAGICVO_HOST_ISA choose others; docs/testing.md).
std::string host_code_paths();

// The name of a CLBlast status code ("kInvalidLeadDimA"), or "status N".
std::string clblast_status_name(int status);

// Which Xgemm kernel parameters CLBlast uses on a device. CLBlast's database has no entry for PoCL's
// CPU device and its fallback is slow there, so on that device the project pins parameters of its
// own (kPinned); elsewhere the database is used. Where `magicvo tune` has stored parameters for the
// device (gemm_tuning.hpp), each float32 product runs its shape class's set (kTuned), and the rule
// above for the rest. Chosen once per device on its first GEMM, unless MAGICVO_GEMM_DEFAULTS=1 asks
// for the database everywhere. `magicvo bench gemm` switches between them to compare side by side.
enum class GemmTuning { kDatabase, kPinned, kTuned };
void set_gemm_tuning(Context& context, GemmTuning tuning);
GemmTuning gemm_tuning(Context& context);
// What the device runs without a tuning file: kPinned on PoCL's CPU device, else kDatabase.
GemmTuning default_gemm_tuning(Context& context);
std::string gemm_tuning_name(GemmTuning tuning);

// Which GEMMs `context` runs, for a benchmark's header: "host (OpenBLAS ... skinny products avx2)"
// or "clblast (pinned PoCL-CPU parameters)".
std::string gemm_description(Context& context);

}  // namespace magicvo
