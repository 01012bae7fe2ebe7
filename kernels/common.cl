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
