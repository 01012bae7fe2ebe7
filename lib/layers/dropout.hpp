#pragma once
// Inverted dropout with a counter-based generator (kernels/dropout.cl): the mask of a call is a
// pure function of (seed, offset, element index), so a run can be replayed and resumed exactly and
// the backward pass regenerates the mask instead of storing it.
#include "layers/module.hpp"

namespace magicvo {

template <typename T>
class Dropout final : public Module<T> {
 public:
  explicit Dropout(double probability = 0.0);
  double probability() const { return probability_; }

  Shape output_shape(const Shape& input) const override { return input; }
  // Training: y = mask(x) / (1 - p), drawing count(x) elements from the pass's stream and
  // remembering where. x's first axis is the batch (see BatchPlace in layers/module.hpp).
  // Evaluation, or p = 0: y = x (the input itself, no copy).
  // y, in training only (an evaluation pass returns x).
  size_t planned_elements(const Shape& input, bool training) const override {
    return training && probability_ > 0 ? element_count(input) : 0;
  }
  const Tensor<T>& forward(const Tensor<T>& x, const Pass& pass) override;
  // dx = the same mask applied to dy (in place when dx is dy).
  void backward(Tensor<T>& dy, Tensor<T>* dx) override;
  void append_state(std::vector<StateTensor<T>>&) override {}
  void init_default(HostRandom&) override {}

  // Applies the mask of draw (seed, offset) to x, into y (may be x); x's element i takes the draw's
  // number first + i.
  static void apply(const Tensor<T>& x, Tensor<T>& y, double probability, uint64_t seed, uint64_t offset,
                    uint64_t first = 0);

 private:
  double probability_;
  bool active_ = false;  // whether the last forward dropped anything
  uint64_t seed_ = 0, offset_ = 0, first_ = 0;
  Tensor<T> x_, y_;
};

extern template class Dropout<float>;
extern template class Dropout<double>;

}  // namespace magicvo
