#pragma once
// What GEMM's dispatch (gemm.cpp) needs from its backends, internal to lib/blas: the host backend
// (host_gemm.cpp) and CLBlast's parameters per shape (clblast_parameters.cpp).
#include <cstddef>

#include "blas/gemm.hpp"
#include "blas/gemm_tuning.hpp"
#include "runtime/tensor.hpp"

namespace magicvo::blas_detail {

// Products with few rows of C against a large B read B once in a skinny product (host_gemm.cpp
// says when): transposed B (kNt) on the host and on CLBlast's devices (kernels/skinny.cl), B as it
// is (kNn) on the host only.
enum class Skinny { kNone, kNt, kNn };
Skinny skinny_form(bool ta, bool tb, size_t m, size_t n, size_t k, size_t batch, size_t element_bytes);

// C = alpha op(A) op(B) + beta C for `batch` products on the host BLAS, the operands mapped; the
// extents are the elements each operand spans.
template <typename T>
void host_gemm(bool ta, bool tb, size_t m, size_t n, size_t k, T alpha, const Tensor<T>& a, size_t lda, size_t stride_a,
               size_t a_extent, const Tensor<T>& b, size_t ldb, size_t stride_b, size_t b_extent, T beta, Tensor<T>& c,
               size_t ldc, size_t stride_c, size_t c_extent, size_t batch);

// Before a CLBlast GEMM of `shape`: the parameters its class runs with put in force.
void select_for(Context& context, const GemmShape& shape);

}  // namespace magicvo::blas_detail
