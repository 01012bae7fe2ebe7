#pragma once
// A dense device tensor: an OpenCL buffer, an element offset into it and a shape (row-major, NCHW
// for images, (B, T, ...) for sequences). Copies share the buffer; `view` makes a window on it.
// float is what training uses; double exists for gradient checks, on devices with cl_khr_fp64.
#include <cstddef>
#include <string>
#include <type_traits>
#include <vector>

#include "runtime/context.hpp"

namespace magicvo {

using Shape = std::vector<size_t>;
size_t element_count(const Shape& shape);
std::string shape_string(const Shape& shape);  // "(2, 3, 4)"
// Fails, naming `what` and both sizes, where `bytes` are more than one buffer on the device may hold
// (CL_DEVICE_MAX_MEM_ALLOC_SIZE: a quarter of the memory, or 1 GiB, on many GPUs), before anything
// is allocated.
void check_single_buffer(const Context& context, uint64_t bytes, const std::string& what);

template <typename T>
class Tensor {
  static_assert(std::is_same_v<T, float> || std::is_same_v<T, double>, "Tensor holds float or double");

 public:
  Tensor() = default;
  // Allocates numel(shape) elements, zero-filled.
  Tensor(Context& context, Shape shape);
  static Tensor from_host(Context& context, Shape shape, const std::vector<T>& values);

  const Shape& shape() const { return shape_; }
  size_t dim(size_t axis) const;
  size_t numel() const { return element_count(shape_); }
  size_t offset() const { return offset_; }  // in elements
  const cl::Buffer& buffer() const { return buffer_; }
  Context& context() const { return *context_; }
  bool empty() const { return context_ == nullptr; }

  // Blocking copies between the host and this tensor's elements.
  void upload(const std::vector<T>& values);
  std::vector<T> download() const;
  void fill(T value);
  // Copies another tensor's elements (same element count) into this one, on the device.
  void copy_from(const Tensor& other);

  // A tensor over `count(shape)` elements starting `offset` elements into this one; shares the buffer.
  Tensor view(size_t offset, Shape shape) const;
  // The same elements with another shape of the same element count.
  Tensor reshaped(Shape shape) const;
  // One flat tensor from this tensor's first element to `last`'s last, both windows on one buffer
  // with `last` starting at or after this one (a run of packed parameters, see layers/parameter.hpp).
  Tensor span_through(const Tensor& last) const;
  // Whether `next` starts on this tensor's buffer right after its last element.
  bool followed_by(const Tensor& next) const;

 private:
  Tensor(Context* context, cl::Buffer buffer, size_t offset, Shape shape)
      : context_(context), buffer_(std::move(buffer)), offset_(offset), shape_(std::move(shape)) {}

  Context* context_ = nullptr;
  cl::Buffer buffer_;
  size_t offset_ = 0;
  Shape shape_;
};

extern template class Tensor<float>;
extern template class Tensor<double>;

}  // namespace magicvo
