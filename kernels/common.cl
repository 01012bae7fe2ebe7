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
