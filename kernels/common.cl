// Prelude prepended to every kernel file by the program cache (lib/runtime/context.cpp).
// Kernels are written once over `real` and built with -DREAL=float for training or
// -DREAL=double -DREAL_IS_DOUBLE=1 for gradient checks on devices with cl_khr_fp64.
#ifndef REAL
#define REAL float
#endif
#ifdef REAL_IS_DOUBLE
#pragma OPENCL EXTENSION cl_khr_fp64 : enable
#endif
typedef REAL real;
// Vector types of `real`, for kernels that stream memory with wide loads (vload4, vload16).
#define MAGICVO_VECTOR_(type, width) type##width
#define MAGICVO_VECTOR(type, width) MAGICVO_VECTOR_(type, width)
typedef MAGICVO_VECTOR(REAL, 4) real4;
typedef MAGICVO_VECTOR(REAL, 16) real16;

// The fixed-shape tree sum of scratch[0 .. size - 1] (size a power of two; every item has written
// its value) into scratch[0]: at each level width = size/2 .. 1, scratch[i] += scratch[i + width]
// for i < width. On a CPU device (-DITEM_CONTIGUOUS: one thread runs a group's items one after
// another) item 0 walks the same tree alone, the same additions in the same order and so the same
// bits, without a barrier per level (each costs PoCL a pass over every item of the group).
// Every item calls it; scratch[0] is readable by all on return.
inline void tree_sum(local real* scratch, const int lid, const int size) {
  barrier(CLK_LOCAL_MEM_FENCE);
#ifdef ITEM_CONTIGUOUS
  if (lid == 0)
    for (int width = size / 2; width > 0; width /= 2)
      for (int i = 0; i < width; ++i) scratch[i] += scratch[i + width];
  barrier(CLK_LOCAL_MEM_FENCE);
#else
  for (int width = size / 2; width > 0; width /= 2) {
    if (lid < width) scratch[lid] += scratch[lid + width];
    barrier(CLK_LOCAL_MEM_FENCE);
  }
#endif
}

// x / d, and x % d through *remainder (d > 0): one division and a multiply-subtract, the same numbers
// as the two operators (C's division truncates, so x - (x / d) * d is x % d for any sign). Where a
// kernel needs both, it takes them from here: clang turns a `/` and a `%` of the same operands into a
// pair whose operand it wraps in LLVM's `freeze`, an instruction Oclgrind 21.10's uninitialised-value
// check cannot run (it abandons the work-item: docs/testing.md, tests/scripts/oclgrind_freeze.c).
inline int divide(const int x, const int d, int* remainder) {
  const int quotient = x / d;
  *remainder = x - quotient * d;
  return quotient;
}

// The sum of a real16's lanes in a fixed pairwise tree, (((s0 + s1) + (s2 + s3)) + ...) + (...).
// The lanes go through a private array (vstore16) rather than .s0 ... .sf: from those, clang's
// vector combining forms shuffles with undefined lanes, on which Oclgrind 21.10's uninitialised-value
// check crashes (docs/testing.md, tests/scripts/oclgrind_shuffle.c). PoCL compiles both alike.
inline real sum_lanes16(const real16 v) {
  real l[16];
  vstore16(v, 0, l);
  return (((l[0] + l[1]) + (l[2] + l[3])) + ((l[4] + l[5]) + (l[6] + l[7]))) +
         (((l[8] + l[9]) + (l[10] + l[11])) + ((l[12] + l[13]) + (l[14] + l[15])));
}
