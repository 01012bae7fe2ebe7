#pragma once
// Skinny products on host memory, for the host GEMM backend (blas/gemm.cpp): C has few rows
// (m <= kHostSkinnyRows, the Bi-LSTM's B·T or B) and B is a large weight matrix, so the product is
// bound by reading B. A general BLAS packs B into panels on every call (OpenBLAS's sgemm_itcopy:
// another pass over 491 MB per call at the paper's size) and pads m to its tile; these read B
// exactly once, in its stored order, with vector loads.
//
// Row-major, as gemm.hpp:
//   nt: C (m x n) = alpha * A (m x k) * B^T + beta * C, B stored n x k (the input projection and
//       the recurrence: every C element a dot product of a row of A with a row of B);
//   nn: C (m x n) = alpha * A (m x k) * B + beta * C,   B stored k x n (the input gradient:
//       every row of B scaled into C's rows).
// beta = 0 writes C without reading it (BLAS's rule: it may hold anything).
//
// Each element of C is one fixed-order sum computed by one thread (threads split C's columns), so
// the bits do not depend on the thread count. They do depend on the instruction set: the code is
// compiled for AVX-512 and for AVX2 (both with FMA) and the CPU picks one at start-up, like OpenBLAS;
// each sums in lanes of its own register width (16 floats or 8).
#include <cstddef>

#include "core/worker_pool.hpp"

namespace magicvo {

constexpr size_t kHostSkinnyRows = 16;

// False on a CPU without AVX2 and FMA: there OpenBLAS keeps these products.
bool host_skinny_available();
// The instruction set the host skinny products run: "avx512", "avx2" or "none" (OpenBLAS instead).
const char* host_skinny_isa();

// float32 (the training's precision; double, for the gradient checks, stays with OpenBLAS), on up
// to `parts` of the pool's threads (1: the caller alone).
void host_skinny_nt(WorkerPool& pool, size_t parts, size_t m, size_t n, size_t k, float alpha, const float* a,
                    size_t lda, const float* b, size_t ldb, float beta, float* c, size_t ldc);
void host_skinny_nn(WorkerPool& pool, size_t parts, size_t m, size_t n, size_t k, float alpha, const float* a,
                    size_t lda, const float* b, size_t ldb, float beta, float* c, size_t ldc);

}  // namespace magicvo
