#include "optim/optimizer.hpp"

#include <algorithm>
#include <cmath>
#include <limits>

#include "core/error.hpp"
#include "core/math.hpp"
#include "runtime/launch.hpp"

namespace magicvo {

double scheduled_learning_rate(const OptimizerConfig& config, uint64_t step) {
  const double base = config.learning_rate;
  if (config.warmup_steps > 0 && step <= config.warmup_steps) return base * double(step) / double(config.warmup_steps);
  if (config.schedule == LearningRateSchedule::kConstant) return base;
  if (config.schedule_steps <= config.warmup_steps)
    fail("optimizer: the cosine schedule needs schedule_steps ({}) beyond warmup_steps ({})", config.schedule_steps,
         config.warmup_steps);
  const double progress = std::min(1.0, double(step - config.warmup_steps) / double(config.schedule_steps - config.warmup_steps));
  const double floor = config.final_fraction * base;
  return floor + (base - floor) * 0.5 * (1.0 + std::cos(kPi * progress));
}

namespace {

template <typename T>
cl::Kernel& optim_kernel(const Tensor<T>& values, const char* name) {
  return values.context().kernel("optim", name, precision_options<T>());
}

}  // namespace

template <typename T>
Optimizer<T>::Optimizer(std::string type, ParameterList<T> parameters)
    : type_(std::move(type)), parameters_(std::move(parameters)), runs_(contiguous_runs(parameters_)) {
  if (!parameters_.empty())
    unit_control_ = Tensor<T>::from_host(parameters_.front()->value.context(), {3}, {T(1), T(1), T(0)});
}

template <typename T>
StateBuffers<T> Optimizer<T>::state_like(T initial) const {
  StateBuffers<T> state;
  for (const auto& run : runs_) {
    state.per_run.emplace_back(run.values.context(), run.values.shape());
    if (initial != T(0)) state.per_run.back().fill(initial);
  }
  for (size_t i = 0; i < parameters_.size(); ++i) {
    const Parameter<T>& p = *parameters_[i];
    const auto run = std::find_if(runs_.begin(), runs_.end(), [&](const auto& r) { return i >= r.begin && i < r.end; });
    state.per_parameter.push_back(run == runs_.end() ? Tensor<T>(p.value.context(), p.value.shape())  // empty
                                                     : state.per_run[size_t(run - runs_.begin())].view(
                                                           p.value.offset() - run->values.offset(), p.value.shape()));
  }
  return state;
}

namespace {

// The segments of one update: each run of parameters split where the scale index changes.
template <typename T, typename Segment>
std::vector<Segment> segments_of(const ParameterList<T>& parameters, const std::vector<ParameterRun<T>>& runs,
                                 const std::vector<int>& scale_index) {
  std::vector<Segment> segments;
  for (size_t r = 0; r < runs.size(); ++r)
    for (size_t i = runs[r].begin; i < runs[r].end;) {
      size_t j = i + 1;
      while (j < runs[r].end && scale_index[j] == scale_index[i]) ++j;
      Segment s;
      s.run = r;
      s.scale_index = scale_index[i];
      s.values = parameters[i]->value.span_through(parameters[j - 1]->value);
      s.gradients = parameters[i]->grad.span_through(parameters[j - 1]->grad);
      s.state_offset = parameters[i]->value.offset() - runs[r].values.offset();
      segments.push_back(s);
      i = j;
    }
  return segments;
}

}  // namespace

template <typename T>
void Optimizer<T>::step() {
  ++steps_;
  update(unit_control_, segments_of<T, Segment>(parameters_, runs_, std::vector<int>(parameters_.size(), 1)));
}

template <typename T>
void Optimizer<T>::step(const Tensor<T>& control, const ParameterList<T>& clipped) {
  if (control.numel() != 3) fail("optimizer: the step's control has {} elements, not 3", control.numel());
  ++steps_;
  std::vector<int> scale_index;
  for (auto* p : parameters_) scale_index.push_back(std::find(clipped.begin(), clipped.end(), p) != clipped.end() ? 0 : 1);
  update(control, segments_of<T, Segment>(parameters_, runs_, scale_index));
}

template <typename T>
void Optimizer<T>::discard_last_step() {
  if (steps_ == 0) fail("optimizer: no step to discard");
  --steps_;
}

namespace {

template <typename T>
class Adagrad final : public Optimizer<T> {
 public:
  Adagrad(const OptimizerConfig& c, ParameterList<T> parameters)
      : Optimizer<T>("adagrad", std::move(parameters)), config_(c), sum_(this->state_like(T(c.initial_accumulator))) {}
  void update(const Tensor<T>& control, const std::vector<typename Optimizer<T>::Segment>& segments) override {
    const T lr_t = T(scheduled_learning_rate(config_, this->steps_) / (1.0 + double(this->steps_ - 1) * config_.lr_decay));
    for (const auto& s : segments)
      launch(s.values.context(), optim_kernel(s.values, "adagrad_step"), cl::NDRange(items_of_16(s.values.numel())),
             as_int(s.values.numel()), s.values, s.gradients, s.state(sum_), lr_t, T(config_.adagrad_eps),
             T(config_.weight_decay), control, s.scale_index);
  }
  std::vector<OptimizerState<T>> state() override {
    std::vector<OptimizerState<T>> out;
    for (size_t i = 0; i < this->parameters_.size(); ++i)
      out.push_back({this->parameters_[i]->name + "/sum", &sum_.per_parameter[i]});
    return out;
  }

 private:
  OptimizerConfig config_;
  StateBuffers<T> sum_;
};

template <typename T>
class Adam final : public Optimizer<T> {
 public:
  Adam(const OptimizerConfig& c, ParameterList<T> parameters)
      : Optimizer<T>("adam", std::move(parameters)),
        config_(c),
        exp_avg_(this->state_like(T(0))),
        exp_avg_sq_(this->state_like(T(0))) {}
  void update(const Tensor<T>& control, const std::vector<typename Optimizer<T>::Segment>& segments) override {
    const double t = double(this->steps_);
    const T step_size = T(scheduled_learning_rate(config_, this->steps_) / (1.0 - std::pow(config_.beta1, t)));
    const T correction2_sqrt = T(std::sqrt(1.0 - std::pow(config_.beta2, t)));
    for (const auto& s : segments)
      launch(s.values.context(), optim_kernel(s.values, "adam_step"), cl::NDRange(items_of_16(s.values.numel())),
             as_int(s.values.numel()), s.values, s.gradients, s.state(exp_avg_), s.state(exp_avg_sq_),
             T(config_.beta1), T(config_.beta2), step_size, correction2_sqrt, T(config_.adam_eps),
             T(config_.weight_decay), control, s.scale_index);
  }
  std::vector<OptimizerState<T>> state() override {
    std::vector<OptimizerState<T>> out;
    for (size_t i = 0; i < this->parameters_.size(); ++i) {
      out.push_back({this->parameters_[i]->name + "/exp_avg", &exp_avg_.per_parameter[i]});
      out.push_back({this->parameters_[i]->name + "/exp_avg_sq", &exp_avg_sq_.per_parameter[i]});
    }
    return out;
  }

 private:
  OptimizerConfig config_;
  StateBuffers<T> exp_avg_, exp_avg_sq_;
};

template <typename T>
class Sgd final : public Optimizer<T> {
 public:
  Sgd(const OptimizerConfig& c, ParameterList<T> parameters)
      : Optimizer<T>("sgd", std::move(parameters)), config_(c) {
    if (c.momentum != 0) buffer_ = this->state_like(T(0));
  }
  void update(const Tensor<T>& control, const std::vector<typename Optimizer<T>::Segment>& segments) override {
    const int first = this->steps_ == 1 ? 1 : 0;
    const T lr = T(scheduled_learning_rate(config_, this->steps_));
    for (const auto& s : segments) {
      const Tensor<T> buffer = buffer_.per_run.empty() ? s.gradients : s.state(buffer_);  // unused without momentum
      launch(s.values.context(), optim_kernel(s.values, "sgd_step"), cl::NDRange(items_of_16(s.values.numel())),
             as_int(s.values.numel()), s.values, s.gradients, buffer, lr, T(config_.momentum),
             T(config_.weight_decay), first, control, s.scale_index);
    }
  }
  std::vector<OptimizerState<T>> state() override {
    std::vector<OptimizerState<T>> out;
    for (size_t i = 0; i < buffer_.per_parameter.size(); ++i)
      out.push_back({this->parameters_[i]->name + "/momentum_buffer", &buffer_.per_parameter[i]});
    return out;
  }

 private:
  OptimizerConfig config_;
  StateBuffers<T> buffer_;
};

}  // namespace

template <typename T>
std::unique_ptr<Optimizer<T>> make_optimizer(const OptimizerConfig& config, ParameterList<T> parameters) {
  if (!(config.learning_rate > 0)) fail("optimizer: learning_rate must be positive, got {}", config.learning_rate);
  if (config.weight_decay < 0) fail("optimizer: weight_decay must not be negative, got {}", config.weight_decay);
  // The adaptive rules divide by sqrt(state) + eps, and the state is 0 for a parameter whose
  // gradients have all been 0 (a frozen or unused one): eps must keep that 0 / 0 from being NaN in
  // the arithmetic the step runs in (T), where a smaller eps is 0 or a subnormal a GPU flushes to 0.
  const double smallest = std::numeric_limits<T>::min();
  if (config.type == OptimizerType::kAdam && !(config.adam_eps >= smallest))
    fail("optimizer.adam_eps = {} would make Adam's step 0/0 = NaN for a parameter whose gradient is 0 "
         "(the step is m / (sqrt(v) + eps), and m and v are 0 there); give at least {} (PyTorch's default is 1e-8)",
         config.adam_eps, smallest);
  if (config.type == OptimizerType::kAdagrad && config.initial_accumulator == 0 && !(config.adagrad_eps >= smallest))
    fail("optimizer.adagrad_eps = {} with optimizer.initial_accumulator = 0 would make Adagrad's step 0/0 = NaN for a "
         "parameter whose gradient is 0 (the step is g / (sqrt(sum g^2) + eps)); give adagrad_eps at least {} "
         "(PyTorch's default is 1e-10), or a positive initial_accumulator",
         config.adagrad_eps, smallest);
  scheduled_learning_rate(config, config.warmup_steps + 1);  // an impossible schedule fails here
  switch (config.type) {
    case OptimizerType::kAdagrad: return std::make_unique<Adagrad<T>>(config, std::move(parameters));
    case OptimizerType::kAdam: return std::make_unique<Adam<T>>(config, std::move(parameters));
    case OptimizerType::kSgd: return std::make_unique<Sgd<T>>(config, std::move(parameters));
  }
  fail("optimizer: type {} has no implementation", int(config.type));
}

template class Optimizer<float>;
template class Optimizer<double>;
template std::unique_ptr<Optimizer<float>> make_optimizer<float>(const OptimizerConfig&, ParameterList<float>);
template std::unique_ptr<Optimizer<double>> make_optimizer<double>(const OptimizerConfig&, ParameterList<double>);

}  // namespace magicvo
