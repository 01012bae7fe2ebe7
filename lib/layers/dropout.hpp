#pragma once
// Inverted dropout with a counter-based generator (kernels/dropout.cl): the mask of a call is a
// pure function of (seed, offset, element index), so a run can be replayed and resumed exactly and
// the backward pass regenerates the mask instead of storing it.
#include "core/philox.hpp"
#include "runtime/tensor.hpp"

namespace magicvo {

template <typename T>
class Dropout {
 public:
  explicit Dropout(double probability = 0.0);
  double probability() const { return probability_; }

  // Training: y = mask(x) / (1 - p), drawing count(x) elements from `stream` and remembering where.
  // x's first axis is the batch (see RandomStream::batch_total).
  // Evaluation, or p = 0: y = x.
  void forward(const Tensor<T>& x, Tensor<T>& y, RandomStream& stream, bool training);
  // dx = the same mask applied to dy (dx may be dy).
  void backward(const Tensor<T>& dy, Tensor<T>& dx) const;

  // Applies the mask of draw (seed, offset) to x, into y (may be x); x's element i takes the draw's
  // number first + i.
  static void apply(const Tensor<T>& x, Tensor<T>& y, double probability, uint64_t seed, uint64_t offset,
                    uint64_t first = 0);

 private:
  double probability_;
  bool active_ = false;  // whether the last forward dropped anything
  uint64_t seed_ = 0, offset_ = 0, first_ = 0;
};

extern template class Dropout<float>;
extern template class Dropout<double>;

}  // namespace magicvo
