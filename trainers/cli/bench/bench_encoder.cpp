// `magicvo bench encoder`: the FlowNetS encoder's forward and backward, time and rate, layer by
// layer and whole.
#include <fmt/format.h>

#include "blas/gemm.hpp"
#include "model/flownet_encoder.hpp"
#include "trainers/cli/bench/benchmarks.hpp"
#include "trainers/cli/timing.hpp"

namespace magicvo::cli {

// Forward and backward of every encoder layer at the given input, timed one layer at a time, and
// the whole encoder end to end. FLOPs count multiply-adds as two; backward = weight gradient plus
// input gradient (conv1 computes no input gradient: its input is the data).
void bench_encoder(const EncoderBenchOptions& o) {
  Context context = Context::open(o.device);
  EncoderConfig config;
  config.width_multiplier = o.width_multiplier;
  FlowNetEncoder<float> encoder(context, config);
  HostRandom random(1);
  encoder.init_default(random);
  fmt::print("device: {}; GEMM: {}\nFlowNetS encoder, input {}x6x{}x{}, width x{}, float32; best of {} runs\n",
             context.info().name, gemm_description(context), o.batch, o.height, o.width,
             o.width_multiplier, o.repeats);
  fmt::print("{:<9} {:<18} {:>16} {:>10} {:>9} {:>10} {:>9}\n", "layer", "shape", "output", "fwd ms", "GF/s",
             "bwd ms", "GF/s");
  Shape shape = {o.batch, 6, o.height, o.width};
  double total_forward = 0, total_backward = 0, flops_forward = 0, flops_backward = 0;
  for (size_t i = 0; i < encoder.layer_count(); ++i) {
    Conv2d<float>& layer = encoder.layer(i);
    const Shape out = layer.output_shape(shape);
    Tensor<float> x(context, shape), dy(context, out), dx(context, shape);
    x.fill(0.5f);
    const double forward_flops = 2.0 * element_count(out) * layer.shape().col_rows();
    const double forward = best_time(context, o.repeats, [&] { layer.forward(x, Pass::evaluation()); });
    const bool input_grad = i > 0;
    const double backward = best_time(context, o.repeats, [&] {
      dy.fill(1.0f);
      layer.backward(dy, input_grad ? &dx : nullptr);
    });
    const double backward_flops = forward_flops * (input_grad ? 2 : 1);
    fmt::print("{:<9} {:<18} {:>16} {:>10.2f} {:>9.1f} {:>10.2f} {:>9.1f}\n", encoder.layer_name(i),
               layer.shape().to_string(), shape_string({out[1], out[2], out[3]}), forward * 1e3,
               forward_flops / forward / 1e9, backward * 1e3, backward_flops / backward / 1e9);
    total_forward += forward;
    total_backward += backward;
    flops_forward += forward_flops;
    flops_backward += backward_flops;
    shape = out;
  }
  fmt::print("{:<9} {:<18} {:>16} {:>10.2f} {:>9.1f} {:>10.2f} {:>9.1f}\n", "sum", "", "", total_forward * 1e3,
             flops_forward / total_forward / 1e9, total_backward * 1e3, flops_backward / total_backward / 1e9);
  Tensor<float> x(context, {o.batch, 6, o.height, o.width});
  Tensor<float> dy(context, encoder.output_shape(x.shape()));
  const double whole = best_time(context, o.repeats, [&] {
    encoder.forward(x, Pass::evaluation());
    dy.fill(1.0f);
    encoder.backward(dy, nullptr);
  });
  fmt::print("whole encoder forward+backward: {:.1f} ms ({:.1f} GF/s), {:.1f} ms per frame pair\n", whole * 1e3,
             (flops_forward + flops_backward) / whole / 1e9, whole * 1e3 / o.batch);
}

}  // namespace magicvo::cli
