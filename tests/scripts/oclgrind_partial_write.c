// Oclgrind 21.10's --uninitialized check after a host write to part of a buffer: the rest of the
// buffer is taken as uninitialised. A buffer is filled by a kernel (8 doubles), one element is
// then rewritten with clEnqueueWriteBuffer, and a kernel reads and rewrites all 8:
//   cc tests/scripts/oclgrind_partial_write.c -lOpenCL -o /tmp/partial && oclgrind --uninitialized /tmp/partial
// reports "Uninitialized value written to global memory" for all 8 elements, the one the host
// wrote among them (the same with `/tmp/partial copy`, which copies the element in from a second
// buffer with clEnqueueCopyBuffer). `/tmp/partial whole` reads the buffer, patches it and writes it all
// back: no report. So on Oclgrind Tensor::upload writes whole buffers
// (Context::writes_whole_buffers); docs/testing.md lists this with the lane's other findings.
#define CL_TARGET_OPENCL_VERSION 120
#include <CL/cl.h>
#include <stdio.h>
#include <string.h>

static const char* source =
    "kernel void fill(global double* y) { y[get_global_id(0)] = 1.0; }\n"
    "kernel void add_one(global double* y) { const int i = get_global_id(0); y[i] = y[i] + 1.0; }\n";

int main(int argc, char** argv) {
  const char* way = argc > 1 ? argv[1] : "write";
  cl_platform_id platform;
  cl_device_id device;
  cl_int error;
  clGetPlatformIDs(1, &platform, NULL);
  clGetDeviceIDs(platform, CL_DEVICE_TYPE_ALL, 1, &device, NULL);
  cl_context context = clCreateContext(NULL, 1, &device, NULL, NULL, &error);
  cl_command_queue queue = clCreateCommandQueue(context, device, 0, &error);
  cl_program program = clCreateProgramWithSource(context, 1, &source, NULL, &error);
  clBuildProgram(program, 1, &device, "", NULL, NULL);
  cl_kernel fill = clCreateKernel(program, "fill", &error), add_one = clCreateKernel(program, "add_one", &error);
  size_t n = 8;
  const double nine = 9;
  cl_mem buffer = clCreateBuffer(context, CL_MEM_READ_WRITE, n * sizeof(double), NULL, &error);
  clSetKernelArg(fill, 0, sizeof buffer, &buffer);
  clEnqueueNDRangeKernel(queue, fill, 1, NULL, &n, NULL, 0, NULL, NULL);
  if (strcmp(way, "whole") == 0) {
    double all[8];
    clEnqueueReadBuffer(queue, buffer, CL_TRUE, 0, sizeof all, all, 0, NULL, NULL);
    all[2] = nine;
    clEnqueueWriteBuffer(queue, buffer, CL_TRUE, 0, sizeof all, all, 0, NULL, NULL);
  } else if (strcmp(way, "copy") == 0) {
    cl_mem one = clCreateBuffer(context, CL_MEM_READ_WRITE, sizeof(double), NULL, &error);
    clEnqueueWriteBuffer(queue, one, CL_TRUE, 0, sizeof(double), &nine, 0, NULL, NULL);
    clEnqueueCopyBuffer(queue, one, buffer, 0, 2 * sizeof(double), sizeof(double), 0, NULL, NULL);
  } else {
    clEnqueueWriteBuffer(queue, buffer, CL_TRUE, 2 * sizeof(double), sizeof(double), &nine, 0, NULL, NULL);
  }
  clSetKernelArg(add_one, 0, sizeof buffer, &buffer);
  clEnqueueNDRangeKernel(queue, add_one, 1, NULL, &n, NULL, 0, NULL, NULL);
  double values[8];
  clEnqueueReadBuffer(queue, buffer, CL_TRUE, 0, sizeof values, values, 0, NULL, NULL);
  printf("%s: %g %g %g (expected 2 2 10)\n", way, values[0], values[1], values[2]);
  return 0;
}
