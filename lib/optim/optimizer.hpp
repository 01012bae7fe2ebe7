#pragma once
// Optimizers on the device, with torch.optim's update rules and defaults: Adagrad (the paper's),
// Adam and SGD with momentum, each with optional L2 weight decay. Their state is exposed by name
// (`<parameter>/sum`, `/exp_avg`, `/exp_avg_sq`, `/momentum_buffer`, and the step count) so
// checkpoints can save and restore it exactly.
#include <memory>
#include <string>
#include <vector>

#include "core/enum_names.hpp"
#include "layers/parameter.hpp"

namespace magicvo {

enum class OptimizerType { kAdagrad, kAdam, kSgd };
inline constexpr EnumNames<OptimizerType, 3> kOptimizerTypeNames{
    {{OptimizerType::kAdagrad, "adagrad"}, {OptimizerType::kAdam, "adam"}, {OptimizerType::kSgd, "sgd"}}};
constexpr const auto& enum_names(OptimizerType) { return kOptimizerTypeNames; }

enum class LearningRateSchedule { kConstant, kCosine };
inline constexpr EnumNames<LearningRateSchedule, 2> kLearningRateScheduleNames{
    {{LearningRateSchedule::kConstant, "constant"}, {LearningRateSchedule::kCosine, "cosine"}}};
constexpr const auto& enum_names(LearningRateSchedule) { return kLearningRateScheduleNames; }

struct OptimizerConfig {
  OptimizerType type = OptimizerType::kAdagrad;
  double learning_rate = 1e-3;
  double weight_decay = 0.0;
  // Adagrad
  double lr_decay = 0.0;
  double initial_accumulator = 0.0;
  double adagrad_eps = 1e-10;
  // Adam
  double beta1 = 0.9, beta2 = 0.999, adam_eps = 1e-8;
  // SGD
  double momentum = 0.0;
  // The learning-rate schedule, a function of the step alone (so a resumed run repeats it):
  // constant, or a linear warm-up over warmup_steps followed by a cosine from learning_rate down
  // to final_fraction * learning_rate at schedule_steps (the trainer sets it to epochs x steps per
  // epoch). For Adagrad it multiplies lr_decay's rate.
  LearningRateSchedule schedule = LearningRateSchedule::kConstant;
  size_t warmup_steps = 0;
  double final_fraction = 0.0;
  size_t schedule_steps = 0;
};

// The base learning rate of optimizer step `step` (1 for the first) under config's schedule.
double scheduled_learning_rate(const OptimizerConfig& config, uint64_t step);

template <typename T>
struct OptimizerState {
  std::string name;  // "<parameter name>/<state name>"
  Tensor<T>* tensor;
};

// An optimizer's per-parameter state (Adam's moments, Adagrad's sums): one tensor per run of
// consecutive parameters (layers/parameter.hpp's contiguous_runs; a packed model is one run), and
// a view of it for each parameter, which checkpoints name.
template <typename T>
struct StateBuffers {
  std::vector<Tensor<T>> per_run;
  std::vector<Tensor<T>> per_parameter;
};

template <typename T>
class Optimizer {
 public:
  virtual ~Optimizer() = default;
  // One update of every parameter from its gradient.
  void step();
  // The same under a step's device-side control (3 elements, see kernels/optim.cl): a gradient is
  // scaled by control[0] where its parameter is in `clipped`, by control[1] elsewhere, and nothing
  // is updated when control[2] != 0. Nothing is read back.
  void step(const Tensor<T>& control, const ParameterList<T>& clipped);
  // The device skipped the last step (its control said so): the step count goes back with it.
  void discard_last_step();
  const std::string& type() const { return type_; }
  uint64_t steps() const { return steps_; }
  void set_steps(uint64_t steps) { steps_ = steps; }
  // The per-parameter state tensors, for checkpoints (loaded in place).
  virtual std::vector<OptimizerState<T>> state() = 0;

 protected:
  Optimizer(std::string type, ParameterList<T> parameters);
  // A stretch of consecutive parameters in one run with one scale index: one launch of an
  // update kernel (a packed model clipped as a whole is one).
  struct Segment {
    size_t run = 0;
    int scale_index = 1;
    Tensor<T> values, gradients;
    size_t state_offset = 0;  // of its first element in the run's state
    Tensor<T> state(const StateBuffers<T>& buffers) const {
      return buffers.per_run[run].view(state_offset, {values.numel()});
    }
  };
  // Enqueues step steps_ (already counted) of every segment with `control`.
  virtual void update(const Tensor<T>& control, const std::vector<Segment>& segments) = 0;
  StateBuffers<T> state_like(T initial) const;
  std::string type_;
  ParameterList<T> parameters_;
  std::vector<ParameterRun<T>> runs_;
  uint64_t steps_ = 0;
  Tensor<T> unit_control_;  // {1, 1, 0}: unscaled, applied
};

template <typename T>
std::unique_ptr<Optimizer<T>> make_optimizer(const OptimizerConfig& config, ParameterList<T> parameters);

}  // namespace magicvo
