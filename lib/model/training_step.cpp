#include "model/training_step.hpp"

#include <cmath>
#include <algorithm>

#include "core/error.hpp"
#include "optim/grad_clip.hpp"
#include "runtime/launch.hpp"

namespace magicvo {

template <typename T>
ParameterList<T> clipped_parameters(MagicVO<T>& model, const ClipConfig& clip) {
  return clip.scope == ClipScope::kAll ? model.parameters() : model.lstm().parameters();
}

template <typename T>
StepResult training_step(MagicVO<T>& model, Optimizer<T>& optimizer, const Tensor<T>& frames, const Tensor<T>& target,
                         RandomStream& stream, const LossConfig& loss, const ClipConfig& clip,
                         GradientExchange<T>* exchange) {
  StepResult result;
  Context& context = model.context();
  {
    ProfiledStage stage(context, "zero gradients");
    model.zero_grad();
  }
  auto& buffers = model.step_buffers();
  if (buffers.control.empty()) buffers.control = Tensor<T>(context, {3});
  Tensor<T>& dpose = buffers.dpose;
  Tensor<T>& control = buffers.control;
  const Tensor<T>* terms = &buffers.loss_terms;
  std::vector<T> term_values;
  if (frames.empty() && !exchange) fail("training step: no frames");
  if (!frames.empty()) {
    const Tensor<T>& pose = model.forward(frames, stream, /*training=*/true);
    if (target.shape() != pose.shape())
      fail("training step: targets have shape {}, the poses {}", shape_string(target.shape()),
           shape_string(pose.shape()));
    if (dpose.empty() || dpose.shape() != pose.shape()) {
      dpose = Tensor<T>(context, pose.shape());
      buffers.loss_terms = Tensor<T>(context, {pose.numel() / kPoseSize});
    }
    {
      ProfiledStage stage(context, "loss");
      const size_t steps = pose.shape()[1];
      pose_loss_terms(pose, target, loss.rotation_weight, dpose, buffers.loss_terms,
                      stream.batch_total ? stream.batch_total * steps : 0);
    }
    model.backward(dpose, exchange ? exchange->ready_callback() : GradientsReady<T>{});
  } else {
    exchange->ready(model.parameters());  // a rank without a window adds zeros
  }
  if (exchange) {
    ProfiledStage stage(context, "gradient exchange");
    exchange->finish();
    terms = &exchange->gather_loss_terms(frames.empty() ? Tensor<T>() : buffers.loss_terms, stream, term_values);
  }
  // Every gradient's sum of squares, then the step's control on the device (the clipping
  // coefficient, and whether anything was not finite), which the optimizer's kernels apply: the
  // update needs no read back, and a non-finite loss or gradient leaves every tensor as it was.
  const ParameterList<T> parameters = model.parameters();
  std::vector<const Tensor<T>*> gradients;
  for (auto* p : parameters) gradients.push_back(&p->grad);
  SquareSums<T> squares;
  ParameterList<T> clipped;
  size_t clip_begin = 0, clip_end = 0;
  {
    ProfiledStage stage(context, "gradient norms");
    squares = enqueue_sums_of_squares(gradients, buffers.square_sums.empty() ? nullptr : &buffers.square_sums);
    buffers.square_sums = squares.partial;
    if (clip.max_norm > 0) {
      clipped = clipped_parameters(model, clip);
      // The clipped set is a run of consecutive parameters (all of them, or the Bi-LSTM's).
      const auto at = std::find(parameters.begin(), parameters.end(), clipped.front());
      clip_begin = size_t(at - parameters.begin());
      clip_end = clip_begin + clipped.size();
      if (clip_end > parameters.size() || !std::equal(clipped.begin(), clipped.end(), at))
        fail("training step: clip.scope '{}' is not a run of consecutive parameters", name_of(clip.scope));
    }
    launch(context, context.kernel("reduce", "step_control", precision_options<T>()), cl::NDRange(1),
           as_int(squares.first.back()), as_int(squares.first[clip_begin]), as_int(squares.first[clip_end]),
           T(clip.max_norm), as_int(terms->numel()), squares.partial.empty() ? control : squares.partial, *terms,
           control);
  }
  {
    ProfiledStage stage(context, "optimizer");
    optimizer.step(control, clipped);
  }
  // The step's one wait: the loss terms (already on the host after an exchange) and the partial
  // sums, read when the update is done.
  std::vector<T> partial;
  {
    ProfiledStage stage(context, "read back");
    if (!exchange) {
      term_values.resize(terms->numel());
      context.queue().enqueueReadBuffer(terms->buffer(), CL_FALSE, terms->offset() * sizeof(T),
                                        term_values.size() * sizeof(T), term_values.data());
    }
    if (!squares.partial.empty()) partial = squares.partial.download();  // blocking, after the read above
  }
  result.loss = pose_loss_from_terms(term_values);
  const std::vector<double> sums = tensor_sums(squares, partial);
  if (!std::isfinite(result.loss)) result.non_finite = "loss";
  for (size_t i = 0; i < parameters.size() && result.non_finite.empty(); ++i)
    if (!std::isfinite(sums[i])) result.non_finite = parameters[i]->name + " (gradient)";
  if (!result.non_finite.empty()) {
    optimizer.discard_last_step();  // the device skipped it
    return result;
  }
  if (clip.max_norm > 0) result.grad_norm = std::sqrt(range_sum(squares, partial, clip_begin, clip_end));
  return result;
}

template StepResult training_step<float>(MagicVO<float>&, Optimizer<float>&, const Tensor<float>&, const Tensor<float>&,
                                         RandomStream&, const LossConfig&, const ClipConfig&, GradientExchange<float>*);
template StepResult training_step<double>(MagicVO<double>&, Optimizer<double>&, const Tensor<double>&,
                                          const Tensor<double>&, RandomStream&, const LossConfig&, const ClipConfig&,
                                          GradientExchange<double>*);
template ParameterList<float> clipped_parameters<float>(MagicVO<float>&, const ClipConfig&);
template ParameterList<double> clipped_parameters<double>(MagicVO<double>&, const ClipConfig&);

}  // namespace magicvo
