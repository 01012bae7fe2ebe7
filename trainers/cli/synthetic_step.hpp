#pragma once
// One training step of a configured model on constant frames and targets: what `bench step` times
// and `tune` records the GEMM shapes of. The optimizer's schedule is lengthened, as the trainer
// would from the epochs; the work of a step does not depend on the rate.
#include <memory>

#include "trainers/config.hpp"
#include "model/magicvo.hpp"
#include "trainers/open_model.hpp"
#include "trainers/training_step.hpp"
#include "optim/optimizer.hpp"

namespace magicvo::cli {

struct SyntheticStep {
  // On `device` (open_model), with the GEMM backend that `gemm` picks.
  SyntheticStep(const std::string& device, const Config& config_, GemmChoice gemm, size_t batch, size_t steps)
      : config(config_),
        opened(open_model<float>(device, config, gemm)),
        context(*opened.context),
        model(*opened.model),
        frames(context, {batch, steps + 1, config.model.frame_channels, config.model.input_height, config.model.input_width}),
        target(context, {batch, steps, PoseHead<float>::kPoseSize}),
        stream{config.seed, 0} {
    config.optimizer.schedule_steps = config.optimizer.warmup_steps + 1000;
    optimizer = make_optimizer<float>(config.optimizer, model.parameters());
    frames.fill(0.5f);
    target.fill(0.01f);
  }

  // With an exchange: this rank's share of a global batch (set `place`).
  void run(GradientExchange<float>* exchange = nullptr) {
    training_step(model, buffers, *optimizer, frames, target, stream, config.loss, config.clip, exchange, place);
  }

  Config config;
  OpenModel<float> opened;
  Context& context;
  MagicVO<float>& model;
  std::unique_ptr<Optimizer<float>> optimizer;
  StepBuffers<float> buffers;
  Tensor<float> frames, target;
  RandomStream stream;
  BatchPlace place;  // where this rank's windows sit in the global batch
};

}  // namespace magicvo::cli
