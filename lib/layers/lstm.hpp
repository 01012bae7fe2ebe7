#pragma once
// Multi-layer, optionally bidirectional LSTM with PyTorch's conventions (nn.LSTM, batch_first):
// gates i, f, g, o; parameters `<prefix>.weight_ih_l{k}` (4H × I), `weight_hh_l{k}` (4H × H),
// `bias_ih_l{k}`, `bias_hh_l{k}`, with `_reverse` for the backward direction; zero initial state;
// input (B, T, I); output (B, T, D·H) with the directions side by side; dropout on the outputs of
// every layer but the last, in training.
//
// Forward, per layer and direction: the input projection of all steps as one GEMM, the recurrence
// as one GEMM per step, gates and cell update fused in one kernel (kernels/lstm.cl). Backward
// through time mirrors it; weight gradients are accumulated by GEMMs in a fixed order, no atomics.
#include <string>
#include <vector>

#include "layers/dropout.hpp"
#include "layers/module.hpp"

namespace magicvo {

struct LstmConfig {
  size_t input_size = 0;
  size_t hidden_size = 0;
  size_t layers = 1;
  bool bidirectional = true;
  double dropout = 0.0;  // between layers, as nn.LSTM's `dropout`
};

template <typename T>
class Lstm final : public Module<T> {
 public:
  Lstm(Context& context, std::string prefix, const LstmConfig& config);

  const LstmConfig& config() const { return config_; }
  size_t directions() const { return config_.bidirectional ? 2 : 1; }
  size_t output_size() const { return directions() * config_.hidden_size; }
  // In nn.LSTM's order: per layer, weight_ih, weight_hh, bias_ih, bias_hh, then the _reverse ones.
  void append_state(std::vector<StateTensor<T>>& state) override;
  // PyTorch's default: every parameter ~ U(-1/sqrt(H), 1/sqrt(H)).
  void init_default(HostRandom& random) override;

  Shape output_shape(const Shape& input) const override;  // (B, T, I) -> (B, T, D·H)
  // allocate()'s buffers (forward makes them in either mode) and the dropouts between layers.
  size_t planned_elements(const Shape& input, bool training) const override;
  // Dropout between layers draws from the pass's stream in training.
  const Tensor<T>& forward(const Tensor<T>& x, const Pass& pass) override;
  // dy is left as it is; dx is (B, T, I).
  void backward(Tensor<T>& dy, Tensor<T>* dx) override;

 private:
  struct Direction {
    Parameter<T> weight_ih, weight_hh, bias_ih, bias_hh;
    Tensor<T> gates, cell, dgates;  // (B, T, 4H), (B, T, H), (B, T, 4H)
  };
  struct Layer {
    std::vector<Direction> directions;
    Tensor<T> input;          // what the last forward read: x, or the layer below's (dropped) output
    Tensor<T> output;         // (B, T, D·H)
    Tensor<T> output_grad;    // gradient of `output`
    Tensor<T> input_grad;     // gradient of this layer's input (B, T, in), for layers above the first
    Dropout<T> dropout;
  };
  void allocate(size_t batch, size_t steps);
  void forward_direction(Layer& layer, Direction& d, size_t direction, const Tensor<T>& input, size_t input_size);
  void backward_direction(Layer& layer, Direction& d, size_t direction, const Tensor<T>& input, size_t input_size,
                          Tensor<T>* input_grad, bool accumulate_input_grad);

  Context* context_;
  std::string prefix_;
  LstmConfig config_;
  std::vector<Layer> layers_;
  size_t batch_ = 0, steps_ = 0;
  Tensor<T> dh_rec_, dc_carry_;    // (B, H) scratch of backward through time
};

extern template class Lstm<float>;
extern template class Lstm<double>;

}  // namespace magicvo
