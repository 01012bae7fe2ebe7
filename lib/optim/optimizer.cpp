#include "optim/optimizer.hpp"

#include <algorithm>
#include <cmath>

#include "core/error.hpp"
#include "core/math.hpp"
#include "runtime/launch.hpp"

namespace magicvo {

namespace {

template <typename T>
std::vector<Tensor<T>> state_like(const ParameterList<T>& parameters, T initial) {
  std::vector<Tensor<T>> state;
  for (const auto* p : parameters) {
    state.emplace_back(p->value.context(), p->value.shape());
    if (initial != T(0)) state.back().fill(initial);
  }
  return state;
}

}  // namespace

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
cl::Kernel& optim_kernel(const Parameter<T>& p, const char* name) {
  return p.value.context().kernel("optim", name, precision_options<T>());
}

}  // namespace

template <typename T>
Optimizer<T>::Optimizer(std::string type, ParameterList<T> parameters)
    : type_(std::move(type)), parameters_(std::move(parameters)) {
  if (!parameters_.empty())
    unit_control_ = Tensor<T>::from_host(parameters_.front()->value.context(), {3}, {T(1), T(1), T(0)});
}

template <typename T>
void Optimizer<T>::step() {
  ++steps_;
  if (!parameters_.empty()) update(unit_control_, std::vector<int>(parameters_.size(), 1));
}

template <typename T>
void Optimizer<T>::step(const Tensor<T>& control, const ParameterList<T>& clipped) {
  if (control.numel() != 3) fail("optimizer: the step's control has {} elements, not 3", control.numel());
  ++steps_;
  std::vector<int> scale_index;
  for (auto* p : parameters_) scale_index.push_back(std::find(clipped.begin(), clipped.end(), p) != clipped.end() ? 0 : 1);
  update(control, scale_index);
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
      : Optimizer<T>("adagrad", std::move(parameters)), config_(c), sum_(state_like(this->parameters_, T(c.initial_accumulator))) {}
  void update(const Tensor<T>& control, const std::vector<int>& scale_index) override {
    const T lr_t = T(scheduled_learning_rate(config_, this->steps_) / (1.0 + double(this->steps_ - 1) * config_.lr_decay));
    for (size_t i = 0; i < this->parameters_.size(); ++i) {
      Parameter<T>& p = *this->parameters_[i];
      launch(p.value.context(), optim_kernel(p, "adagrad_step"), cl::NDRange(p.value.numel()),
             as_int(p.value.numel()), p.value, p.grad, sum_[i], lr_t, T(config_.adagrad_eps), T(config_.weight_decay),
             control, scale_index[i]);
    }
  }
  std::vector<OptimizerState<T>> state() override {
    std::vector<OptimizerState<T>> out;
    for (size_t i = 0; i < sum_.size(); ++i) out.push_back({this->parameters_[i]->name + "/sum", &sum_[i]});
    return out;
  }

 private:
  OptimizerConfig config_;
  std::vector<Tensor<T>> sum_;
};

template <typename T>
class Adam final : public Optimizer<T> {
 public:
  Adam(const OptimizerConfig& c, ParameterList<T> parameters)
      : Optimizer<T>("adam", std::move(parameters)),
        config_(c),
        exp_avg_(state_like(this->parameters_, T(0))),
        exp_avg_sq_(state_like(this->parameters_, T(0))) {}
  void update(const Tensor<T>& control, const std::vector<int>& scale_index) override {
    const double t = double(this->steps_);
    const T step_size = T(scheduled_learning_rate(config_, this->steps_) / (1.0 - std::pow(config_.beta1, t)));
    const T correction2_sqrt = T(std::sqrt(1.0 - std::pow(config_.beta2, t)));
    for (size_t i = 0; i < this->parameters_.size(); ++i) {
      Parameter<T>& p = *this->parameters_[i];
      launch(p.value.context(), optim_kernel(p, "adam_step"), cl::NDRange(p.value.numel()),
             as_int(p.value.numel()), p.value, p.grad, exp_avg_[i], exp_avg_sq_[i], T(config_.beta1), T(config_.beta2),
             step_size, correction2_sqrt, T(config_.adam_eps), T(config_.weight_decay), control, scale_index[i]);
    }
  }
  std::vector<OptimizerState<T>> state() override {
    std::vector<OptimizerState<T>> out;
    for (size_t i = 0; i < exp_avg_.size(); ++i) {
      out.push_back({this->parameters_[i]->name + "/exp_avg", &exp_avg_[i]});
      out.push_back({this->parameters_[i]->name + "/exp_avg_sq", &exp_avg_sq_[i]});
    }
    return out;
  }

 private:
  OptimizerConfig config_;
  std::vector<Tensor<T>> exp_avg_, exp_avg_sq_;
};

template <typename T>
class Sgd final : public Optimizer<T> {
 public:
  Sgd(const OptimizerConfig& c, ParameterList<T> parameters)
      : Optimizer<T>("sgd", std::move(parameters)), config_(c) {
    if (c.momentum != 0) buffer_ = state_like(this->parameters_, T(0));
  }
  void update(const Tensor<T>& control, const std::vector<int>& scale_index) override {
    const int first = this->steps_ == 1 ? 1 : 0;
    const T lr = T(scheduled_learning_rate(config_, this->steps_));
    for (size_t i = 0; i < this->parameters_.size(); ++i) {
      Parameter<T>& p = *this->parameters_[i];
      const Tensor<T>& buffer = buffer_.empty() ? p.grad : buffer_[i];  // unused without momentum
      launch(p.value.context(), optim_kernel(p, "sgd_step"), cl::NDRange(p.value.numel()),
             as_int(p.value.numel()), p.value, p.grad, buffer, lr, T(config_.momentum),
             T(config_.weight_decay), first, control, scale_index[i]);
    }
  }
  std::vector<OptimizerState<T>> state() override {
    std::vector<OptimizerState<T>> out;
    for (size_t i = 0; i < buffer_.size(); ++i)
      out.push_back({this->parameters_[i]->name + "/momentum_buffer", &buffer_[i]});
    return out;
  }

 private:
  OptimizerConfig config_;
  std::vector<Tensor<T>> buffer_;
};

}  // namespace

template <typename T>
std::unique_ptr<Optimizer<T>> make_optimizer(const OptimizerConfig& config, ParameterList<T> parameters) {
  if (!(config.learning_rate > 0)) fail("optimizer: learning_rate must be positive, got {}", config.learning_rate);
  if (config.weight_decay < 0) fail("optimizer: weight_decay must not be negative, got {}", config.weight_decay);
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
