// A skinny product for the Bi-LSTM's input projection and recurrence: C (ROWS x n) = alpha * A
// (ROWS x k) * B^T + beta * C, row-major, with ROWS (at most 16: B*T rows, or B) fixed at build
// time, against a large weight matrix B (n x k) that it reads exactly once, 16 elements at a time.
// A general GEMM pads ROWS to its tile and packs or re-reads B; the product is bound by memory.
// Every element is a fixed-order sum: the same operands give the same bits on a device.
// When beta is 0, C is written without being read (BLAS's convention: it may hold anything).
//
// lib/blas/gemm.cpp routes here on the CLBlast backend; the host backend (CPU devices) runs
// blas/host_skinny.hpp instead, which on PoCL's 2 cores took 48-58 ms for 6 x 4000 x 30720 where
// this kernel took 60-66. A matching kernel for B untransposed (the input gradient, 16 columns
// per item walking down B) was no faster than OpenBLAS on PoCL (61 against 63 ms) and slower
// inside the step, so it was not kept.

#ifndef ROWS  // set by lib/blas/gemm.cpp; these defaults let the file build on its own
#define ROWS 1
#endif
#ifndef SKINNY_GROUP
#define SKINNY_GROUP 8
#endif

// C[i, j] = dot(A[i, :], B[j, :]). One work-group of SKINNY_GROUP items per
// column j; the items split row j of B, read 16 at a time, and a fixed-shape tree adds their sums.
// How an item walks the row is chosen per device type, as in kernels/reduce.cl: interleaved
// vectors on a GPU (coalesced), a contiguous run per item on a CPU (-DITEM_CONTIGUOUS).
kernel __attribute__((reqd_work_group_size(SKINNY_GROUP, 1, 1))) void skinny_nt(
    const int n, const int k, const real alpha, const real beta, global const real* a, const int a_offset,
    const int lda, global const real* b, const int b_offset, const int ldb, global real* c, const int c_offset,
    const int ldc) {
  local real scratch[ROWS * SKINNY_GROUP];
  const int j = get_group_id(0), lid = get_local_id(0);
  global const real* A = a + a_offset;
  global const real* Bj = b + b_offset + j * ldb;
  const int vectors = k / 16;
  real16 acc[ROWS];
#pragma unroll
  for (int i = 0; i < ROWS; ++i) acc[i] = 0;
#ifdef ITEM_CONTIGUOUS
  const int per_item = (vectors + SKINNY_GROUP - 1) / SKINNY_GROUP;
  const int end = min(vectors, (lid + 1) * per_item);
  for (int v = lid * per_item; v < end; ++v) {
#else
  for (int v = lid; v < vectors; v += SKINNY_GROUP) {
#endif
    const real16 bv = vload16(v, Bj);
#pragma unroll
    for (int i = 0; i < ROWS; ++i) acc[i] += vload16(v, A + i * lda) * bv;
  }
#pragma unroll
  for (int i = 0; i < ROWS; ++i) {
    real sum = sum_lanes16(acc[i]);
    if (lid == 0)  // the last k % 16 terms
      for (int kk = vectors * 16; kk < k; ++kk) sum += A[i * lda + kk] * Bj[kk];
    scratch[i * SKINNY_GROUP + lid] = sum;
  }
  barrier(CLK_LOCAL_MEM_FENCE);
  for (int width = SKINNY_GROUP / 2; width > 0; width /= 2) {
    if (lid < width)
#pragma unroll
      for (int i = 0; i < ROWS; ++i) scratch[i * SKINNY_GROUP + lid] += scratch[i * SKINNY_GROUP + lid + width];
    barrier(CLK_LOCAL_MEM_FENCE);
  }
  if (lid == 0)
#pragma unroll
    for (int i = 0; i < ROWS; ++i) {
      real value = alpha * scratch[i * SKINNY_GROUP];
      if (beta != (real)0) value += beta * c[c_offset + i * ldc + j];
      c[c_offset + i * ldc + j] = value;
    }
}
