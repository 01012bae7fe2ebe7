#include "trainers/training_step.hpp"

#include <cmath>
#include <algorithm>

#include "core/error.hpp"
#include "optim/grad_clip.hpp"
#include "runtime/launch.hpp"

namespace magicvo {

template <typename T>
ParameterList<T> clipped_parameters(MagicVO<T>& model, const ClipConfig& clip) {
  // A query over the model's named parameters: all of them, or those of the LSTM (named "lstm.").
  return clip.scope == ClipScope::kAll ? model.parameters() : parameters_with_prefix(model.parameters(), "lstm.");
}

namespace {

// Forward, the loss terms and backward (on a rank without a window, zero gradients), then, with
// ranks, the exchange's sums. Returns the loss terms: the device's, or after an exchange the global
// batch's, whose values are then already in term_values.
template <typename T>
const Tensor<T>& loss_and_gradients(MagicVO<T>& model, StepBuffers<T>& buffers, const Tensor<T>& frames, const Tensor<T>& target,
                                    RandomStream& stream, BatchPlace place, const LossConfig& loss, GradientExchange<T>* exchange,
                                    std::vector<T>& term_values) {
  Context& context = model.context();
  if (frames.empty() && !exchange) fail("training step: no frames");
  if (!frames.empty()) {
    const Tensor<T>& pose = model.forward(frames, Pass::training_with(stream, place));
    if (target.shape() != pose.shape())
      fail("training step: targets have shape {}, the poses {}", shape_string(target.shape()),
           shape_string(pose.shape()));
    if (buffers.dpose.empty() || buffers.dpose.shape() != pose.shape()) {
      buffers.dpose = Tensor<T>(context, pose.shape());
      buffers.loss_terms = Tensor<T>(context, {pose.numel() / kPoseSize});
    }
    {
      ProfiledStage stage(context, "loss");
      const size_t steps = pose.shape()[1];
      pose_loss_terms(pose, target, loss.rotation_weight, buffers.dpose, buffers.loss_terms,
                      place.total ? place.total * steps : 0);
    }
    model.set_gradients_ready(exchange ? exchange->ready_callback() : GradientsReady<T>{});
    model.backward(buffers.dpose);
  } else {
    exchange->ready(model.parameters());  // a rank without a window adds zeros
  }
  if (!exchange) return buffers.loss_terms;
  ProfiledStage stage(context, "gradient exchange");
  exchange->finish();
  return exchange->gather_loss_terms(frames.empty() ? Tensor<T>() : buffers.loss_terms, stream, term_values);
}

// Every gradient's sum of squares, and the clipped set as a range of the parameters.
template <typename T>
struct GradientSquares {
  SquareSums<T> squares;
  ParameterList<T> clipped;
  size_t clip_begin = 0, clip_end = 0;
};

// The sums of squares, then the step's control on the device (the clipping coefficient, and
// whether anything was not finite), which the optimizer's kernels apply: the update needs no read
// back, and a non-finite loss or gradient leaves every tensor as it was.
template <typename T>
GradientSquares<T> enqueue_step_control(MagicVO<T>& model, StepBuffers<T>& buffers, const ParameterList<T>& parameters, const ClipConfig& clip,
                                        const Tensor<T>& terms) {
  Context& context = model.context();
  if (buffers.control.empty()) buffers.control = Tensor<T>(context, {3});
  ProfiledStage stage(context, "gradient norms");
  std::vector<const Tensor<T>*> gradients;
  for (auto* p : parameters) gradients.push_back(&p->grad);
  GradientSquares<T> g;
  g.squares = enqueue_sums_of_squares(gradients, &buffers.square_sums);
  buffers.square_sums = g.squares;
  if (clip.max_norm > 0) {
    g.clipped = clipped_parameters(model, clip);
    // The clipped set is a run of consecutive parameters (all of them, or the Bi-LSTM's).
    const auto at = std::find(parameters.begin(), parameters.end(), g.clipped.front());
    g.clip_begin = size_t(at - parameters.begin());
    g.clip_end = g.clip_begin + g.clipped.size();
    if (g.clip_end > parameters.size() || !std::equal(g.clipped.begin(), g.clipped.end(), at))
      fail("training step: clip.scope '{}' is not a run of consecutive parameters", name_of(clip.scope));
  }
  const SquareSums<T>& sq = g.squares;
  launch(context, context.kernel("reduce", "step_control", precision_options<T>()), cl::NDRange(1),
         as_int(sq.first.back()), as_int(sq.first[g.clip_begin]), as_int(sq.first[g.clip_end]), T(clip.max_norm),
         as_int(terms.numel()), sq.partial.empty() ? buffers.control : sq.partial, terms, buffers.control);
  return g;
}

}  // namespace

template <typename T>
StepResult training_step(MagicVO<T>& model, StepBuffers<T>& buffers, Optimizer<T>& optimizer, const Tensor<T>& frames,
                         const Tensor<T>& target, RandomStream& stream, const LossConfig& loss, const ClipConfig& clip,
                         GradientExchange<T>* exchange, BatchPlace place) {
  Context& context = model.context();
  {
    ProfiledStage stage(context, "zero gradients");
    model.zero_grad();
  }
  std::vector<T> term_values;
  const Tensor<T>& terms = loss_and_gradients(model, buffers, frames, target, stream, place, loss, exchange, term_values);
  const ParameterList<T> parameters = model.parameters();
  const GradientSquares<T> g = enqueue_step_control(model, buffers, parameters, clip, terms);
  {
    ProfiledStage stage(context, "optimizer");
    optimizer.step(buffers.control, g.clipped);
  }
  // The step's one wait: the loss terms (already on the host after an exchange) and the partial
  // sums, read when the update is done.
  std::vector<T> partial;
  {
    ProfiledStage stage(context, "read back");
    if (!exchange) {
      term_values.resize(terms.numel());
      context.queue().enqueueReadBuffer(terms.buffer(), CL_FALSE, terms.offset() * sizeof(T),
                                        term_values.size() * sizeof(T), term_values.data());
    }
    if (!g.squares.partial.empty()) partial = g.squares.partial.download();  // blocking, after the read above
  }
  StepResult result;
  result.loss = pose_loss_from_terms(term_values);
  const std::vector<double> sums = tensor_sums(g.squares, partial);
  if (!std::isfinite(result.loss)) result.non_finite = "loss";
  for (size_t i = 0; i < parameters.size() && result.non_finite.empty(); ++i)
    if (!std::isfinite(sums[i])) result.non_finite = parameters[i]->name + " (gradient)";
  if (!result.non_finite.empty()) {
    optimizer.discard_last_step();  // the device skipped it
    return result;
  }
  if (clip.max_norm > 0) result.grad_norm = std::sqrt(range_sum(g.squares, partial, g.clip_begin, g.clip_end));
  return result;
}

template <typename T>
size_t planned_step_elements(MagicVO<T>& model, size_t batch, size_t steps) {
  const ModelConfig& c = model.config();
  const Shape frames{batch, steps + 1, c.frame_channels, c.input_height, c.input_width};
  const size_t poses = batch * steps * kPoseSize;
  return model.planned_elements(frames, true) + element_count(frames) + poses  // the frames, the targets
         + poses + batch * steps + 3;                                           // dpose, loss_terms, control
}

template size_t planned_step_elements<float>(MagicVO<float>&, size_t, size_t);
template size_t planned_step_elements<double>(MagicVO<double>&, size_t, size_t);
template StepResult training_step<float>(MagicVO<float>&, StepBuffers<float>&, Optimizer<float>&, const Tensor<float>&, const Tensor<float>&,
                                         RandomStream&, const LossConfig&, const ClipConfig&, GradientExchange<float>*, BatchPlace);
template StepResult training_step<double>(MagicVO<double>&, StepBuffers<double>&, Optimizer<double>&, const Tensor<double>&,
                                          const Tensor<double>&, RandomStream&, const LossConfig&, const ClipConfig&,
                                          GradientExchange<double>*, BatchPlace);
template ParameterList<float> clipped_parameters<float>(MagicVO<float>&, const ClipConfig&);
template ParameterList<double> clipped_parameters<double>(MagicVO<double>&, const ClipConfig&);

}  // namespace magicvo
