#include "layers/lstm.hpp"

#include <cmath>

#include "blas/gemm.hpp"
#include "core/error.hpp"
#include "layers/activation.hpp"
#include "runtime/launch.hpp"

namespace magicvo {

template <typename T>
Lstm<T>::Lstm(Context& context, std::string prefix, const LstmConfig& config)
    : context_(&context), prefix_(std::move(prefix)), config_(config) {
  if (config.input_size == 0 || config.hidden_size == 0 || config.layers == 0)
    fail("LSTM '{}': input size, hidden size and layer count must be positive ({}, {}, {})", prefix_,
         config.input_size, config.hidden_size, config.layers);
  const size_t h = config.hidden_size;
  for (size_t l = 0; l < config.layers; ++l) {
    Layer layer{{}, {}, {}, {}, {}, Dropout<T>(l + 1 < config.layers ? config.dropout : 0.0)};
    const size_t in = l == 0 ? config.input_size : directions() * h;
    for (size_t d = 0; d < directions(); ++d) {
      const std::string suffix = "_l" + std::to_string(l) + (d == 1 ? "_reverse" : "");
      layer.directions.push_back(Direction{Parameter<T>(context, prefix_ + ".weight_ih" + suffix, {4 * h, in}),
                                           Parameter<T>(context, prefix_ + ".weight_hh" + suffix, {4 * h, h}),
                                           Parameter<T>(context, prefix_ + ".bias_ih" + suffix, {4 * h}),
                                           Parameter<T>(context, prefix_ + ".bias_hh" + suffix, {4 * h}),
                                           {},
                                           {},
                                           {}});
    }
    layers_.push_back(std::move(layer));
  }
}

template <typename T>
void Lstm<T>::append_state(std::vector<StateTensor<T>>& state) {
  for (auto& layer : layers_)
    for (auto& d : layer.directions)
      for (Parameter<T>* p : {&d.weight_ih, &d.weight_hh, &d.bias_ih, &d.bias_hh}) append_parameter(state, *p);
}

template <typename T>
Shape Lstm<T>::output_shape(const Shape& input) const {
  if (input.size() != 3 || input[2] != config_.input_size)
    fail("LSTM '{}': input must be (B, T, {}), got {}", prefix_, config_.input_size, shape_string(input));
  return {input[0], input[1], output_size()};
}

template <typename T>
void Lstm<T>::init_default(HostRandom& random) {
  const double bound = 1.0 / std::sqrt(static_cast<double>(config_.hidden_size));
  for (auto* p : this->parameters()) p->init_uniform(random, bound);
}

template <typename T>
size_t Lstm<T>::planned_elements(const Shape& input, bool training) const {
  const Shape out = output_shape(input);
  const size_t rows = input[0] * input[1], h = config_.hidden_size;
  size_t total = 2 * input[0] * h;  // dh_rec_, dc_carry_
  for (size_t l = 0; l < layers_.size(); ++l) {
    total += directions() * rows * (4 * h + h + 4 * h);  // gates, cell, dgates
    total += (l > 0 ? 3 : 2) * rows * output_size();     // output, output_grad, input_grad above the first
    total += layers_[l].dropout.planned_elements(out, training);
  }
  return total;
}

template <typename T>
void Lstm<T>::allocate(size_t batch, size_t steps) {
  if (batch == batch_ && steps == steps_) return;
  const size_t h = config_.hidden_size;
  for (size_t l = 0; l < layers_.size(); ++l) {
    Layer& layer = layers_[l];
    for (auto& d : layer.directions) {
      d.gates = Tensor<T>(*context_, {batch, steps, 4 * h});
      d.cell = Tensor<T>(*context_, {batch, steps, h});
      d.dgates = Tensor<T>(*context_, {batch, steps, 4 * h});
    }
    layer.output = Tensor<T>(*context_, {batch, steps, output_size()});
    layer.output_grad = Tensor<T>(*context_, {batch, steps, output_size()});
    layer.input_grad = l > 0 ? Tensor<T>(*context_, {batch, steps, output_size()}) : Tensor<T>();
  }
  dh_rec_ = Tensor<T>(*context_, {batch, h});
  dc_carry_ = Tensor<T>(*context_, {batch, h});
  batch_ = batch;
  steps_ = steps;
}

namespace {
// The rest of a tensor from `offset` on, for GEMM operands that start mid-buffer.
template <typename T>
Tensor<T> from(const Tensor<T>& tensor, size_t offset) {
  return tensor.view(offset, {tensor.numel() - offset});
}
}  // namespace

template <typename T>
void Lstm<T>::forward_direction(Layer& layer, Direction& d, size_t direction, const Tensor<T>& input,
                                size_t input_size) {
  const size_t h = config_.hidden_size, b = batch_, steps = steps_, out_stride = output_size();
  const bool reverse = direction == 1;
  const size_t column = direction * h;  // the direction's half of each output row (PyTorch's order)
  // Input projection of every step at once: gates (B·T × 4H) = x (B·T × I) · W_ih^T.
  gemm<T>(Transpose::kNo, Transpose::kYes, b * steps, 4 * h, input_size, T(1), input, input_size, d.weight_ih.value,
          input_size, T(0), d.gates, 4 * h);
  cl::Kernel& cell = context_->kernel("lstm", "lstm_cell_forward", precision_options<T>());
  for (size_t s = 0; s < steps; ++s) {
    const long t = reverse ? long(steps - 1 - s) : long(s);
    const long t_prev = s == 0 ? -1 : (reverse ? t + 1 : t - 1);
    if (t_prev >= 0) {
      // gates[:, t] += h_{t_prev} (B × H, rows T·D·H apart) · W_hh^T
      Tensor<T> gates_t = from(d.gates, size_t(t) * 4 * h);
      gemm<T>(Transpose::kNo, Transpose::kYes, b, 4 * h, h, T(1), from(layer.output, size_t(t_prev) * out_stride + column),
              steps * out_stride, d.weight_hh.value, h, T(1), gates_t, steps * 4 * h);
    }
    launch(*context_, cell, cl::NDRange(h, b), as_int(h), as_int(steps), int(t), int(t_prev), d.gates,
           d.bias_ih.value, d.bias_hh.value, d.cell, layer.output, as_int(out_stride), as_int(column));
  }
}

template <typename T>
const Tensor<T>& Lstm<T>::forward(const Tensor<T>& x, const Pass& pass) {
  output_shape(x.shape());
  if (x.dim(0) == 0 || x.dim(1) == 0) fail("LSTM '{}': empty input {}", prefix_, shape_string(x.shape()));
  allocate(x.dim(0), x.dim(1));
  const Tensor<T>* input = &x;
  size_t input_size = config_.input_size;
  for (size_t l = 0; l < layers_.size(); ++l) {
    Layer& layer = layers_[l];
    layer.input = *input;
    for (size_t d = 0; d < directions(); ++d)
      forward_direction(layer, layer.directions[d], d, *input, input_size);
    input = layer.dropout.probability() > 0 ? &layer.dropout.forward(layer.output, pass) : &layer.output;
    input_size = output_size();
  }
  return layers_.back().output;
}

template <typename T>
void Lstm<T>::backward_direction(Layer& layer, Direction& d, size_t direction, const Tensor<T>& input,
                                 size_t input_size, Tensor<T>* input_grad, bool accumulate_input_grad) {
  const size_t h = config_.hidden_size, b = batch_, steps = steps_, out_stride = output_size();
  const bool reverse = direction == 1;
  const size_t column = direction * h;  // the direction's half of each output row
  cl::Kernel& cell = context_->kernel("lstm", "lstm_cell_backward", precision_options<T>());
  for (size_t s = 0; s < steps; ++s) {
    // Steps in the opposite order to forward: the last step the direction computed comes first.
    const long t = reverse ? long(s) : long(steps - 1 - s);
    const long t_prev = reverse ? (t + 1 < long(steps) ? t + 1 : -1) : t - 1;
    launch(*context_, cell, cl::NDRange(h, b), as_int(h), as_int(steps), int(t), int(t_prev), d.gates,
           d.cell, layer.output_grad, as_int(out_stride), as_int(column), dh_rec_, s > 0 ? 1 : 0, dc_carry_, d.dgates);
    if (t_prev >= 0) {
      // The gradient h_{t_prev} receives through the recurrence: dgates[:, t] (B × 4H) · W_hh (4H × H).
      gemm<T>(Transpose::kNo, Transpose::kNo, b, h, 4 * h, T(1), from(d.dgates, size_t(t) * 4 * h), steps * 4 * h,
              d.weight_hh.value, h, T(0), dh_rec_, h);
    }
  }
  if (steps > 1) {
    // dW_hh += sum over b and the steps with a predecessor of dgates[b, t]^T · h[b, t_prev], batch by batch.
    for (size_t i = 0; i < b; ++i) {
      const size_t first_t = reverse ? 0 : 1, first_prev = reverse ? 1 : 0;
      gemm<T>(Transpose::kYes, Transpose::kNo, 4 * h, h, steps - 1, T(1),
              from(d.dgates, (i * steps + first_t) * 4 * h), 4 * h,
              from(layer.output, (i * steps + first_prev) * out_stride + column), out_stride, T(1), d.weight_hh.grad, h);
    }
  }
  const size_t rows = b * steps;
  gemm<T>(Transpose::kYes, Transpose::kNo, 4 * h, input_size, rows, T(1), d.dgates, 4 * h, input, input_size, T(1),
          d.weight_ih.grad, input_size);
  bias_grad_accumulate<T>(d.dgates, rows, 4 * h, 1, d.bias_ih.grad);
  bias_grad_accumulate<T>(d.dgates, rows, 4 * h, 1, d.bias_hh.grad);
  if (input_grad)
    gemm<T>(Transpose::kNo, Transpose::kNo, rows, input_size, 4 * h, T(1), d.dgates, 4 * h, d.weight_ih.value,
            input_size, accumulate_input_grad ? T(1) : T(0), *input_grad, input_size);
}

template <typename T>
void Lstm<T>::backward(Tensor<T>& dy, Tensor<T>* dx) {
  if (layers_.front().input.empty()) fail("LSTM '{}': backward called before forward", prefix_);
  const Shape expected = {batch_, steps_, output_size()};
  if (dy.shape() != expected)
    fail("LSTM '{}': output gradient has shape {}, expected {}", prefix_, shape_string(dy.shape()),
         shape_string(expected));
  const Tensor<T>& x = layers_.front().input;
  if (dx && dx->shape() != x.shape())
    fail("LSTM '{}': input gradient has shape {}, the input {}", prefix_, shape_string(dx->shape()),
         shape_string(x.shape()));
  layers_.back().output_grad.copy_from(dy);
  for (size_t l = layers_.size(); l-- > 0;) {
    Layer& layer = layers_[l];
    const size_t input_size = l == 0 ? config_.input_size : output_size();
    Tensor<T>* input_grad = l == 0 ? dx : &layer.input_grad;
    for (size_t d = 0; d < directions(); ++d)
      backward_direction(layer, layer.directions[d], d, layer.input, input_size, input_grad,
                         d > 0);
    if (l > 0) {
      Layer& below = layers_[l - 1];
      if (below.dropout.probability() > 0)
        below.dropout.backward(layer.input_grad, &below.output_grad);
      else
        below.output_grad.copy_from(layer.input_grad);
    }
  }
}

template class Lstm<float>;
template class Lstm<double>;

}  // namespace magicvo
