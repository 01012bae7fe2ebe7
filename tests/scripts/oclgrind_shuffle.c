// Oclgrind 21.10's --uninitialized check crashes (SIGSEGV) on a shufflevector with undefined mask
// lanes: its handler compares the lane's index with llvm::Value::UndefValueVal (a value kind) where
// LLVM marks an undefined lane with -1, so the lane reads its shadow from far outside the vector.
// Clang's vector combining emits such shuffles for a sum of a vector's lanes taken as .s0 + .s1 + ...:
// `lanes` below crashes; `array` (the lanes through a private array, as sum_lanes16 in
// kernels/common.cl takes them) gives 120 with no report.
//   cc tests/scripts/oclgrind_shuffle.c -lOpenCL -o /tmp/shuffle && oclgrind --uninitialized /tmp/shuffle [lanes|array]
#define CL_TARGET_OPENCL_VERSION 120
#include <CL/cl.h>
#include <stdio.h>
#include <string.h>

static const char* source =
    "kernel void lanes(global const float* x, global float* y) {\n"
    "  const float16 s = vload16(0, x);\n"
    "  y[0] = (((s.s0 + s.s1) + (s.s2 + s.s3)) + ((s.s4 + s.s5) + (s.s6 + s.s7))) +\n"
    "         (((s.s8 + s.s9) + (s.sa + s.sb)) + ((s.sc + s.sd) + (s.se + s.sf))); }\n"
    "kernel void array(global const float* x, global float* y) {\n"
    "  float l[16];\n"
    "  vstore16(vload16(0, x), 0, l);\n"
    "  y[0] = (((l[0] + l[1]) + (l[2] + l[3])) + ((l[4] + l[5]) + (l[6] + l[7]))) +\n"
    "         (((l[8] + l[9]) + (l[10] + l[11])) + ((l[12] + l[13]) + (l[14] + l[15]))); }\n";

int main(int argc, char** argv) {
  const char* way = argc > 1 ? argv[1] : "lanes";
  cl_platform_id platform;
  cl_device_id device;
  cl_int error;
  clGetPlatformIDs(1, &platform, NULL);
  clGetDeviceIDs(platform, CL_DEVICE_TYPE_ALL, 1, &device, NULL);
  cl_context context = clCreateContext(NULL, 1, &device, NULL, NULL, &error);
  cl_command_queue queue = clCreateCommandQueue(context, device, 0, &error);
  cl_program program = clCreateProgramWithSource(context, 1, &source, NULL, &error);
  clBuildProgram(program, 1, &device, "", NULL, NULL);
  cl_kernel kernel = clCreateKernel(program, strcmp(way, "array") == 0 ? "array" : "lanes", &error);
  float x[16], y = 0;
  for (int i = 0; i < 16; ++i) x[i] = (float)i;
  cl_mem xb = clCreateBuffer(context, CL_MEM_READ_WRITE, sizeof x, NULL, &error);
  cl_mem yb = clCreateBuffer(context, CL_MEM_READ_WRITE, sizeof y, NULL, &error);
  clEnqueueWriteBuffer(queue, xb, CL_TRUE, 0, sizeof x, x, 0, NULL, NULL);
  clEnqueueWriteBuffer(queue, yb, CL_TRUE, 0, sizeof y, &y, 0, NULL, NULL);
  clSetKernelArg(kernel, 0, sizeof xb, &xb);
  clSetKernelArg(kernel, 1, sizeof yb, &yb);
  size_t one = 1;
  clEnqueueNDRangeKernel(queue, kernel, 1, NULL, &one, NULL, 0, NULL, NULL);
  clEnqueueReadBuffer(queue, yb, CL_TRUE, 0, sizeof y, &y, 0, NULL, NULL);
  printf("%s: the sum of 0 .. 15: %g (expected 120)\n", way, y);
  return 0;
}
