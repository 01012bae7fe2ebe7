#include "model/training_step.hpp"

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
  model.zero_grad();
  const Tensor<T>& pose = model.forward(frames, stream, /*training=*/true);
  if (target.shape() != pose.shape())
    fail("training step: targets have shape {}, the poses {}", shape_string(target.shape()), shape_string(pose.shape()));
  Tensor<T> dpose(pose.context(), pose.shape());
  result.loss = pose_loss(pose, target, loss.rotation_weight, dpose);
  model.backward(dpose);
  if (clip.max_norm > 0) result.grad_norm = clip_grad_norm(clipped_parameters(model, clip), clip.max_norm);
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
