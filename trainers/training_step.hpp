#pragma once
// One training step: zero the gradients, forward, the pose loss, backward, the finiteness of the
// loss and of every gradient, gradient clipping, the optimizer's update. Everything is enqueued on
// the device, the clipping coefficient and the finiteness check included (the optimizer's kernels
// apply them); the step reads back once, at its end. Shared by the trainer, the PyTorch parity
// test and `magicvo bench step`.
#include <string>

#include "dist/gradient_exchange.hpp"
#include "model/magicvo.hpp"
#include "optim/optimizer.hpp"

namespace magicvo {

struct LossConfig {
  double rotation_weight = 100.0;  // w of equation 5 (DeepVO's value)
};

// Which gradients clipping measures and scales: the Bi-LSTM's (the paper's), or every parameter's.
enum class ClipScope { kLstm, kAll };
inline constexpr EnumNames<ClipScope, 2> kClipScopeNames{{{ClipScope::kLstm, "lstm"}, {ClipScope::kAll, "all"}}};
constexpr const auto& enum_names(ClipScope) { return kClipScopeNames; }

struct ClipConfig {
  double max_norm = 1.0;  // 0 turns clipping off
  ClipScope scope = ClipScope::kLstm;
};

struct StepResult {
  double loss = 0;
  double grad_norm = 0;  // of the clipped set, before clipping (0 when clipping is off)
  // Empty, or the first tensor that held a NaN or an infinity: "loss", or a parameter's name with
  // " (gradient)". Every gradient is looked at, whatever clip.scope says; when one is not finite
  // the optimizer's update is not applied (parameters, optimizer state and step count unchanged).
  std::string non_finite;
};

// A training step's own device buffers (the loss's gradient and terms, the step's control, the
// gradients' partial sums), kept by whoever runs the steps so that a step after the first
// allocates nothing; training_step sizes them.
template <typename T>
struct StepBuffers {
  Tensor<T> dpose, loss_terms, control;
  SquareSums<T> square_sums;
};

// Data-parallel training: `exchange` is given, frames and target hold this rank's share of the
// global batch (empty tensors when it has no window), and `place` says where the share sits. The
// loss is the global batch's mean, every rank gets the global batch's gradient, and so the same
// update (see lib/dist/gradient_exchange.hpp).
template <typename T>
StepResult training_step(MagicVO<T>& model, StepBuffers<T>& buffers, Optimizer<T>& optimizer, const Tensor<T>& frames,
                         const Tensor<T>& target, RandomStream& stream, const LossConfig& loss, const ClipConfig& clip,
                         GradientExchange<T>* exchange = nullptr, BatchPlace place = {});

// The device memory, in elements of T, that the first training step on `batch` windows of `steps`
// pairs allocates beside the parameters, their gradients and the optimizer's state (allocated
// before it): the model's pass (MagicVO::planned_elements), the frames and targets uploaded for it,
// the loss's gradient and terms, the step's control. The gradients' partial sums (a few values a
// tensor), CLBlast's GEMM scratch (asked at each GEMM) and, with ranks, the gathered loss terms are
// left out: each is checked when made.
template <typename T>
size_t planned_step_elements(MagicVO<T>& model, size_t batch, size_t steps);

// The parameters `clip` applies to.
template <typename T>
ParameterList<T> clipped_parameters(MagicVO<T>& model, const ClipConfig& clip);

}  // namespace magicvo
