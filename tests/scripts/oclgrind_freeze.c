// Oclgrind 21.10's --uninitialized check cannot run LLVM's `freeze`, which clang emits where a kernel
// takes both x / d and x % d of the same operands (the division-remainder pair's operand is frozen):
// `OCLGRIND FATAL ERROR ... Unsupported instruction: freeze`, and the work-item is abandoned, so the
// kernel's results are wrong (0 0 here). Written as one division and a multiply-subtract (`divide`,
// in kernels/common.cl, as the convolutions take them) no pair forms: no report, the right 1 2.
//   cc tests/scripts/oclgrind_freeze.c -lOpenCL -o /tmp/freeze && oclgrind --uninitialized /tmp/freeze [pair|divide]
#define CL_TARGET_OPENCL_VERSION 120
#include <CL/cl.h>
#include <stdio.h>
#include <string.h>

static const char* source =
    "kernel void pair(const int d, global int* y) {\n"
    "  const int x = get_global_id(0); y[2 * x] = x % d; y[2 * x + 1] = x / d; }\n"
    "kernel void divide(const int d, global int* y) {\n"
    "  const int x = get_global_id(0); const int q = x / d; y[2 * x] = x - q * d; y[2 * x + 1] = q; }\n";

int main(int argc, char** argv) {
  const char* way = argc > 1 ? argv[1] : "pair";
  cl_platform_id platform;
  cl_device_id device;
  cl_int error;
  clGetPlatformIDs(1, &platform, NULL);
  clGetDeviceIDs(platform, CL_DEVICE_TYPE_ALL, 1, &device, NULL);
  cl_context context = clCreateContext(NULL, 1, &device, NULL, NULL, &error);
  cl_command_queue queue = clCreateCommandQueue(context, device, 0, &error);
  cl_program program = clCreateProgramWithSource(context, 1, &source, NULL, &error);
  clBuildProgram(program, 1, &device, "", NULL, NULL);
  cl_kernel kernel = clCreateKernel(program, strcmp(way, "divide") == 0 ? "divide" : "pair", &error);
  size_t n = 8;
  int three = 3, values[16] = {0};
  cl_mem buffer = clCreateBuffer(context, CL_MEM_READ_WRITE, sizeof values, NULL, &error);
  clEnqueueWriteBuffer(queue, buffer, CL_TRUE, 0, sizeof values, values, 0, NULL, NULL);
  clSetKernelArg(kernel, 0, sizeof three, &three);
  clSetKernelArg(kernel, 1, sizeof buffer, &buffer);
  clEnqueueNDRangeKernel(queue, kernel, 1, NULL, &n, NULL, 0, NULL, NULL);
  clEnqueueReadBuffer(queue, buffer, CL_TRUE, 0, sizeof values, values, 0, NULL, NULL);
  printf("%s: 7 %% 3 and 7 / 3: %d %d (expected 1 2)\n", way, values[14], values[15]);
  return 0;
}
