#pragma once
// The one contract of every layer and composite (after dlprimitives' Operator, llm.c's paired
// forward/backward and PyTorch's state_dict):
// - forward(x, pass) returns the module's own output, valid until its next forward. The module
//   keeps a view of x for backward: the caller leaves x unchanged until then.
// - backward(dy, dx) takes the gradient of the last forward's output. The module may overwrite dy
//   (it is scratch from then on). Parameter gradients are added into (they accumulate until
//   zeroed); dx, when non-null, is written, not added into.
// - append_state lists the module's named tensors: parameters (trained) and buffers (saved, not
//   trained: batch norm's running statistics), in state_dict order, under the names PyTorch gives
//   them. Checkpoints, pretrained loading, freezing and clipping are queries over that list.
// - planned_elements(input, training) is the device memory, in elements of T, that the module's
//   first pass on inputs of that shape allocates (outputs, values kept for backward, gradients,
//   scratch), which later passes of that shape reuse. training: a training forward and its
//   backward; else an evaluation forward. A run's memory plan sums it before the first of them is
//   allocated (trainers/trainer.cpp); tests compare it with what a pass allocates.
// Sequential composes modules under the same contract.
#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include "core/error.hpp"
#include "core/philox.hpp"
#include "core/random.hpp"
#include "layers/parameter.hpp"

namespace magicvo {

// How a forward pass runs: in training (dropout draws from `stream`, batch norm uses the batch's
// statistics and updates its running ones) or in evaluation.
// Where a pass's batch sits in a global batch (data-parallel training): its windows are first ..
// first + B - 1 of `total`. A draw over a (B, ...) tensor then reserves the global batch's numbers
// and each window takes those it would take in one process, so a window's dropout mask does not
// depend on the rank it lands on. total 0: the tensor is the whole batch.
struct BatchPlace {
  uint64_t first = 0, total = 0;
};

struct Pass {
  bool training = false;
  RandomStream* stream = nullptr;
  BatchPlace place;

  static Pass evaluation() { return {}; }
  static Pass training_with(RandomStream& stream, BatchPlace place = {}) { return {true, &stream, place}; }
  RandomStream& random(const std::string& module) const {
    if (!stream) fail("{}: a training pass needs a random stream", module);
    return *stream;
  }
};

// One named tensor of a module's state: a parameter (value and gradient) or a buffer (value only).
template <typename T>
struct StateTensor {
  std::string name;
  Tensor<T>* value = nullptr;
  Parameter<T>* parameter = nullptr;  // null for a buffer
  bool trainable() const { return parameter != nullptr; }
};

template <typename T>
class Module {
 public:
  virtual ~Module() = default;

  virtual Shape output_shape(const Shape& input) const = 0;
  virtual const Tensor<T>& forward(const Tensor<T>& x, const Pass& pass) = 0;
  virtual void backward(Tensor<T>& dy, Tensor<T>* dx) = 0;
  virtual void append_state(std::vector<StateTensor<T>>& state) = 0;
  virtual size_t planned_elements(const Shape& input, bool training) const = 0;
  // Draws the module's initial parameters (each layer's default, see its header).
  virtual void init_default(HostRandom& random) = 0;
  // The signs (1 for > 0) of every LeakyReLU output of the last forward, for the gradient check's
  // kink detection; nothing for a module without one.
  virtual void append_activation_signs(std::vector<uint8_t>& /*signs*/) const {}

  std::vector<StateTensor<T>> state() {
    std::vector<StateTensor<T>> list;
    append_state(list);
    return list;
  }
  ParameterList<T> parameters() {
    ParameterList<T> list;
    for (const auto& s : state())
      if (s.parameter) list.push_back(s.parameter);
    return list;
  }
  std::vector<StateTensor<T>> buffers() {
    std::vector<StateTensor<T>> list;
    for (const auto& s : state())
      if (!s.parameter) list.push_back(s);
    return list;
  }
};

// Signs (1 for > 0) of a tensor's elements, appended to `signs` (append_activation_signs).
template <typename T>
void append_signs(const Tensor<T>& tensor, std::vector<uint8_t>& signs) {
  for (T value : tensor.download()) signs.push_back(value > T(0) ? 1 : 0);
}

template <typename T>
void append_parameter(std::vector<StateTensor<T>>& state, Parameter<T>& parameter) {
  state.push_back({parameter.name, &parameter.value, &parameter});
}

// Modules run one after the other; backward runs them in reverse through gradient buffers of its
// own, telling `gradients_ready` (when set) after each module's backward.
template <typename T>
class Sequential : public Module<T> {
 public:
  template <typename M>
  M& add(std::unique_ptr<M> module) {
    M& added = *module;
    modules_.push_back(std::move(module));
    gradients_.clear();
    return added;
  }
  size_t size() const { return modules_.size(); }
  Module<T>& operator[](size_t i) { return *modules_.at(i); }
  void set_gradients_ready(GradientsReady<T> ready) { ready_ = std::move(ready); }

  Shape output_shape(const Shape& input) const override {
    Shape shape = input;
    for (const auto& m : modules_) shape = m->output_shape(shape);
    return shape;
  }
  const Tensor<T>& forward(const Tensor<T>& x, const Pass& pass) override {
    if (modules_.empty()) fail("Sequential: no module to run");
    const Tensor<T>* y = &x;
    for (auto& m : modules_) y = &m->forward(*y, pass);
    input_shape_ = x.shape();
    context_ = &x.context();
    return *y;
  }
  // Each module's, and backward's gradients between them.
  size_t planned_elements(const Shape& input, bool training) const override {
    size_t total = 0;
    Shape shape = input;
    for (size_t i = 0; i < modules_.size(); ++i) {
      total += modules_[i]->planned_elements(shape, training);
      shape = modules_[i]->output_shape(shape);
      if (training && i + 1 < modules_.size()) total += element_count(shape);  // allocate_gradients
    }
    return total;
  }
  void backward(Tensor<T>& dy, Tensor<T>* dx) override {
    if (!context_) fail("Sequential: backward called before forward");
    allocate_gradients();
    for (size_t i = modules_.size(); i-- > 0;) {
      Tensor<T>& upstream = i + 1 == modules_.size() ? dy : gradients_[i];
      modules_[i]->backward(upstream, i == 0 ? dx : &gradients_[i - 1]);
      if (ready_) ready_(modules_[i]->parameters());
    }
  }
  void append_state(std::vector<StateTensor<T>>& state) override {
    for (auto& m : modules_) m->append_state(state);
  }
  void init_default(HostRandom& random) override {
    for (auto& m : modules_) m->init_default(random);
  }
  void append_activation_signs(std::vector<uint8_t>& signs) const override {
    for (const auto& m : modules_) m->append_activation_signs(signs);
  }

 private:
  // Allocated at the first backward for an input shape (an evaluation needs none).
  void allocate_gradients() {
    if (gradients_.size() + 1 == modules_.size() && gradients_shape_ == input_shape_) return;
    gradients_.clear();
    Shape shape = input_shape_;
    for (size_t i = 0; i + 1 < modules_.size(); ++i) {
      shape = modules_[i]->output_shape(shape);
      gradients_.emplace_back(*context_, shape);
    }
    gradients_shape_ = input_shape_;
  }

  std::vector<std::unique_ptr<Module<T>>> modules_;
  std::vector<Tensor<T>> gradients_;  // gradients_[i]: of module i's output
  Shape input_shape_, gradients_shape_;
  Context* context_ = nullptr;
  GradientsReady<T> ready_;
};

}  // namespace magicvo
