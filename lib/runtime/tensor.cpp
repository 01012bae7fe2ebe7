#include "runtime/tensor.hpp"

#include <cstring>

#include <algorithm>

#include "core/error.hpp"
#include "runtime/launch.hpp"

namespace magicvo {

size_t element_count(const Shape& shape) {
  size_t count = 1;
  for (size_t extent : shape) count *= extent;
  return count;
}

std::string shape_string(const Shape& shape) {
  std::string out = "(";
  for (size_t i = 0; i < shape.size(); ++i) out += (i ? ", " : "") + std::to_string(shape[i]);
  return out + ")";
}

void check_single_buffer(const Context& context, uint64_t bytes, const std::string& what) {
  const uint64_t limit = context.info().max_allocation_bytes;
  if (bytes > limit)
    fail_as<DeviceError>("{} needs {} bytes ({:.1f} MiB), over the largest buffer '{}' allows ({} bytes, {:.1f} MiB: "
         "CL_DEVICE_MAX_MEM_ALLOC_SIZE); a smaller model, batch or input size would fit",
         what, bytes, double(bytes) / (1 << 20), context.info().name, limit, double(limit) / (1 << 20));
}

template <typename T>
Tensor<T>::Tensor(Context& context, Shape shape) : context_(&context), shape_(std::move(shape)) {
  if constexpr (std::is_same_v<T, double>) {
    if (!context.has_fp64())
      fail_as<DeviceError>("double-precision tensor requested on '{}', which lacks cl_khr_fp64", context.info().name);
  }
  const size_t bytes = std::max<size_t>(numel(), 1) * sizeof(T);
  check_single_buffer(context, bytes, "tensor " + shape_string(shape_));
  context.check_allocation(bytes, "tensor " + shape_string(shape_));
  buffer_ = context.new_buffer(bytes, "tensor " + shape_string(shape_));
  context.account_allocation(buffer_, bytes);
  if (!context.writes_whole_buffers()) fill(T(0));  // there new_buffer has zeroed it
}

template <typename T>
Tensor<T> Tensor<T>::from_host(Context& context, Shape shape, const std::vector<T>& values) {
  Tensor tensor(context, std::move(shape));
  tensor.upload(values);
  return tensor;
}

template <typename T>
size_t Tensor<T>::dim(size_t axis) const {
  if (axis >= shape_.size()) fail("axis {} out of range for tensor of shape {}", axis, shape_string(shape_));
  return shape_[axis];
}

template <typename T>
void Tensor<T>::upload(const std::vector<T>& values) {
  if (values.size() != numel())
    fail("upload of {} values into tensor of shape {} ({} elements)", values.size(), shape_string(shape_), numel());
  if (values.empty()) return;
  const size_t bytes = values.size() * sizeof(T);
  if (context_->writes_whole_buffers() && bytes < buffer_.getInfo<CL_MEM_SIZE>()) {
    const size_t whole = buffer_.getInfo<CL_MEM_SIZE>();
    // Oclgrind 21.10 takes the rest of a buffer as uninitialised after a host write to part of it
    // (and after some copies into part of it), so its memory checks then report every later read
    // (docs/testing.md; the reproduction: tests/scripts/oclgrind_partial_write.c). There the whole
    // buffer is read, patched and written back: slow, and only on that simulator.
    std::vector<unsigned char> all(whole);
    context_->queue().enqueueReadBuffer(buffer_, CL_TRUE, 0, whole, all.data());
    std::memcpy(all.data() + offset_ * sizeof(T), values.data(), bytes);
    context_->queue().enqueueWriteBuffer(buffer_, CL_TRUE, 0, whole, all.data());
    return;
  }
  context_->queue().enqueueWriteBuffer(buffer_, CL_TRUE, offset_ * sizeof(T), bytes, values.data());
}

template <typename T>
std::vector<T> Tensor<T>::download() const {
  std::vector<T> values(numel());
  if (values.empty()) return values;
  context_->queue().enqueueReadBuffer(buffer_, CL_TRUE, offset_ * sizeof(T), values.size() * sizeof(T),
                                      values.data());
  return values;
}

template <typename T>
void Tensor<T>::fill(T value) {
  if (numel() == 0) return;
  launch(*context_, context_->kernel("elementwise", "fill", precision_options<T>()), cl::NDRange(items_of_16(numel())),
         as_int(numel()), value, *this);
}

template <typename T>
void Tensor<T>::copy_from(const Tensor& other) {
  if (other.numel() != numel())
    fail("copy of tensor {} into tensor {}: element counts differ", shape_string(other.shape_), shape_string(shape_));
  if (numel() == 0) return;
  if (context_->writes_whole_buffers()) {  // Oclgrind mistracks copies into part of a buffer (see upload)
    launch(*context_, context_->kernel("elementwise", "scale", precision_options<T>()), cl::NDRange(numel()),
           as_int(numel()), T(1), other, *this);  // 1 x is x, exactly
    return;
  }
  context_->queue().enqueueCopyBuffer(other.buffer_, buffer_, other.offset_ * sizeof(T), offset_ * sizeof(T),
                                      numel() * sizeof(T));
}

template <typename T>
Tensor<T> Tensor<T>::view(size_t offset, Shape shape) const {
  const size_t count = element_count(shape);
  if (offset + count > numel())
    fail("view of {} elements at offset {} runs past the end of tensor {} ({} elements)", count, offset,
         shape_string(shape_), numel());
  return Tensor(context_, buffer_, offset_ + offset, std::move(shape));
}

template <typename T>
Tensor<T> Tensor<T>::span_through(const Tensor& last) const {
  if (empty() || last.empty() || buffer_() != last.buffer_() || last.offset_ < offset_)
    fail("span of tensors {} and {}: not windows on one buffer in that order", shape_string(shape_),
         shape_string(last.shape_));
  return Tensor(context_, buffer_, offset_, {last.offset_ + last.numel() - offset_});
}

template <typename T>
bool Tensor<T>::followed_by(const Tensor& next) const {
  return !empty() && !next.empty() && buffer_() == next.buffer_() && next.offset_ == offset_ + numel();
}

template <typename T>
Tensor<T> Tensor<T>::reshaped(Shape shape) const {
  if (element_count(shape) != numel())
    fail("cannot reshape tensor {} to {}: element counts differ", shape_string(shape_), shape_string(shape));
  return view(0, std::move(shape));
}

template class Tensor<float>;
template class Tensor<double>;

}  // namespace magicvo
