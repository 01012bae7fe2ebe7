// Oclgrind 21.10's --uninitialized check keeps one shadow per buffer slot and, at every host write,
// replaces it by a new one of the write's size (Uninitialized::hostMemoryStore allocates afresh);
// a store past a shadow's end is dropped and a load past it reads as uninitialised. A buffer of 8
// doubles is filled by a kernel, touched from the host as `way` says, then a kernel reads and
// rewrites all 8:
//   cc tests/scripts/oclgrind_partial_write.c -lOpenCL -o /tmp/partial && oclgrind --uninitialized /tmp/partial [way]
//   write   one element rewritten with clEnqueueWriteBuffer: all 8 reported, the one written among them;
//   copy    the element copied in from a second buffer with clEnqueueCopyBuffer: the same;
//   map     the element mapped with CL_MAP_WRITE alone and written: the same;
//   reused  nothing, but the buffer takes the slot of a released one of 2 doubles: the 6 past them
//           are reported (the fill's stores there were dropped);
//   whole   the buffer read, patched and written back whole: none.
// So on Oclgrind (Context::writes_whole_buffers) a new buffer is zeroed by a host write of all of it
// (Context::new_buffer), Tensor::upload writes whole buffers, Tensor::copy_from copies with a kernel
// and the host GEMM maps C for reading too; docs/testing.md lists this with the lane's other findings.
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
  if (strcmp(way, "reused") == 0) {
    size_t two = 2;
    cl_mem small = clCreateBuffer(context, CL_MEM_READ_WRITE, two * sizeof(double), NULL, &error);
    clSetKernelArg(fill, 0, sizeof small, &small);
    clEnqueueNDRangeKernel(queue, fill, 1, NULL, &two, NULL, 0, NULL, NULL);
    clFinish(queue);
    clReleaseMemObject(small);
  }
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
  } else if (strcmp(way, "map") == 0) {
    double* element = clEnqueueMapBuffer(queue, buffer, CL_TRUE, CL_MAP_WRITE, 2 * sizeof(double), sizeof(double), 0,
                                         NULL, NULL, &error);
    *element = nine;
    clEnqueueUnmapMemObject(queue, buffer, element, 0, NULL, NULL);
  } else if (strcmp(way, "reused") == 0) {
    // no host access: the fill alone has written every element
  } else {
    clEnqueueWriteBuffer(queue, buffer, CL_TRUE, 2 * sizeof(double), sizeof(double), &nine, 0, NULL, NULL);
  }
  clSetKernelArg(add_one, 0, sizeof buffer, &buffer);
  clEnqueueNDRangeKernel(queue, add_one, 1, NULL, &n, NULL, 0, NULL, NULL);
  double values[8];
  clEnqueueReadBuffer(queue, buffer, CL_TRUE, 0, sizeof values, values, 0, NULL, NULL);
  printf("%s: %g %g %g (expected 2 2 %g)\n", way, values[0], values[1], values[2],
         strcmp(way, "reused") == 0 ? 2.0 : 10.0);
  return 0;
}
