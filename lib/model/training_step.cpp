#include "model/training_step.hpp"

#include <cmath>
#include <map>

#include "core/error.hpp"
#include "optim/grad_clip.hpp"

namespace magicvo {

template <typename T>
ParameterList<T> clipped_parameters(MagicVO<T>& model, const ClipConfig& clip) {
  if (clip.scope == "all") return model.parameters();
  if (clip.scope == "lstm") return model.lstm().parameters();
  fail("clip.scope must be 'lstm' or 'all', got '{}'", clip.scope);
}

template <typename T>
StepResult training_step(MagicVO<T>& model, Optimizer<T>& optimizer, const Tensor<T>& frames, const Tensor<T>& target,
                         RandomStream& stream, const LossConfig& loss, const ClipConfig& clip) {
  StepResult result;
  Context& context = model.context();
  {
    ProfiledStage stage(context, "zero gradients");
    model.zero_grad();
  }
  const Tensor<T>& pose = model.forward(frames, stream, /*training=*/true);
  if (target.shape() != pose.shape())
    fail("training step: targets have shape {}, the poses {}", shape_string(target.shape()), shape_string(pose.shape()));
  Tensor<T> dpose(pose.context(), pose.shape());
  {
    ProfiledStage stage(context, "loss (read)");
    result.loss = pose_loss(pose, target, loss.rotation_weight, dpose);
  }
  if (!std::isfinite(result.loss)) {
    result.non_finite = "loss";
    return result;
  }
  model.backward(dpose);
  // Each gradient's sum of squares once (a fixed-order reduction): the finiteness check of every
  // tensor and the clipped set's norm, summed in the clipped set's order.
  const ParameterList<T> parameters = model.parameters();
  std::vector<const Tensor<T>*> gradients;
  for (auto* p : parameters) gradients.push_back(&p->grad);
  std::vector<double> sums;
  {
    ProfiledStage stage(context, "gradient norms (read)");
    sums = sums_of_squares(gradients);  // one blocking read for all
  }
  std::map<const Parameter<T>*, double> squares;
  for (size_t i = 0; i < parameters.size(); ++i) {
    if (!std::isfinite(sums[i])) {
      result.non_finite = parameters[i]->name + " (gradient)";
      return result;
    }
    squares[parameters[i]] = sums[i];
  }
  if (clip.max_norm > 0) {
    const ParameterList<T> clipped = clipped_parameters(model, clip);
    double sum = 0;
    for (const auto* p : clipped) sum += squares.at(p);
    result.grad_norm = std::sqrt(sum);
    ProfiledStage stage(context, "clipping");
    clip_to_norm(clipped, result.grad_norm, clip.max_norm);
  }
  ProfiledStage stage(context, "optimizer");
  optimizer.step();
  return result;
}

template StepResult training_step<float>(MagicVO<float>&, Optimizer<float>&, const Tensor<float>&, const Tensor<float>&,
                                         RandomStream&, const LossConfig&, const ClipConfig&);
template StepResult training_step<double>(MagicVO<double>&, Optimizer<double>&, const Tensor<double>&,
                                          const Tensor<double>&, RandomStream&, const LossConfig&, const ClipConfig&);
template ParameterList<float> clipped_parameters<float>(MagicVO<float>&, const ClipConfig&);
template ParameterList<double> clipped_parameters<double>(MagicVO<double>&, const ClipConfig&);

}  // namespace magicvo
