#include "gradcheck/checks.hpp"

#include <fmt/format.h>

#include <algorithm>

#include "core/error.hpp"
#include "layers/activation.hpp"
#include "layers/batch_norm.hpp"
#include "layers/conv2d.hpp"
#include "layers/dropout.hpp"
#include "layers/linear.hpp"
#include "layers/lstm.hpp"
#include "model/flownet_encoder.hpp"
#include "model/pose_head.hpp"

namespace magicvo {

namespace {

template <typename T>
GradCheckOptions<T> options_for(uint64_t seed, size_t max_points = 24) {
  GradCheckOptions<T> options;
  options.seed = seed;
  options.max_points = max_points;
  return options;
}

template <typename T>
Tensor<T> random_tensor(Context& context, Shape shape, HostRandom& random, double scale = 1.0) {
  std::vector<T> values(element_count(shape));
  for (auto& v : values) v = static_cast<T>(random.uniform(-scale, scale));
  return Tensor<T>::from_host(context, std::move(shape), values);
}

// The check of any module (layers/module.hpp): its input and every parameter by name, through a
// training (or evaluation) pass replayed from the same stream at every evaluation (the
// same dropout masks each time), with the module's own LeakyReLU signs for kink detection. backward
// may overwrite its dy, so it gets a copy of the harness's.
template <typename T>
std::vector<GradCheckRow> check_module(const std::string& layer, std::shared_ptr<Module<T>> module, const Tensor<T>& x,
                                       uint64_t seed, size_t max_points, bool training = true) {
  auto input = std::make_shared<Tensor<T>>(x);
  auto dx = std::make_shared<Tensor<T>>(x.context(), x.shape());
  auto dy_copy = std::make_shared<Tensor<T>>(x.context(), module->output_shape(x.shape()));
  Differentiable<T> f;
  f.layer = layer;
  f.tensors.push_back({"input", *input, *dx});
  for (auto* p : module->parameters()) f.tensors.push_back({p->name, p->value, p->grad});
  f.forward = [=] {
    RandomStream stream{seed, 0};
    return module->forward(*input, training ? Pass::training_with(stream) : Pass::evaluation());
  };
  f.backward = [=](const Tensor<T>& dy) {
    dy_copy->copy_from(dy);
    module->backward(*dy_copy, dx.get());
  };
  f.activation_signs = [=] {
    std::vector<uint8_t> signs;
    module->append_activation_signs(signs);
    return signs;
  };
  return check_gradients(f, options_for<T>(seed, max_points));
}

template <typename T>
std::vector<GradCheckRow> check_conv(Context& context, Conv2dShape shape, bool leaky, Shape input,
                                     ConvAlgorithm algorithm, uint64_t seed) {
  HostRandom random(seed);
  auto conv = std::make_shared<Conv2d<T>>(context, "conv", shape, leaky);
  conv->set_algorithm(algorithm);
  conv->init_default(random);
  return check_module<T>("conv", conv, random_tensor<T>(context, input, random), seed, 24);
}

// The fused bias + LeakyReLU kernels alone (layers/activation.hpp), which every layer uses.
template <typename T>
std::vector<GradCheckRow> check_bias_leaky_relu(Context& context, uint64_t seed) {
  HostRandom random(seed);
  const Shape shape = {3, 5, 4, 3};
  auto x = std::make_shared<Tensor<T>>(random_tensor<T>(context, shape, random));
  auto bias = std::make_shared<Tensor<T>>(random_tensor<T>(context, {5}, random, 0.5));
  auto dx = std::make_shared<Tensor<T>>(context, shape);
  auto dbias = std::make_shared<Tensor<T>>(context, Shape{5});
  auto y = std::make_shared<Tensor<T>>(context, shape);
  Differentiable<T> f;
  f.layer = "bias_leaky_relu";
  f.tensors = {{"input", *x, *dx}, {"bias", *bias, *dbias}};
  f.forward = [=] {
    y->copy_from(*x);
    bias_activation_forward<T>(*y, bias.get(), 5, 12, true);
    return *y;
  };
  f.backward = [=](const Tensor<T>& dy) {
    leaky_relu_backward<T>(dy, *y, *dx);
    bias_grad_accumulate<T>(*dx, 3, 5, 12, *dbias);
  };
  f.activation_signs = [=] {
    std::vector<uint8_t> signs;
    append_signs(*y, signs);
    return signs;
  };
  return check_gradients(f, options_for<T>(seed, 200));
}

// Batch norm in training (the statistics depend on the input) and in evaluation (running
// statistics drawn away from 0 and 1), with and without its LeakyReLU, on maps and on (N, C).
template <typename T>
std::vector<GradCheckRow> check_batch_norm(Context& context, Shape input, bool leaky, bool training, uint64_t seed) {
  HostRandom random(seed);
  auto norm = std::make_shared<BatchNorm<T>>(context, "bn", input[1], leaky);
  norm->weight().value.copy_from(random_tensor<T>(context, {input[1]}, random, 1.5));
  norm->bias().value.copy_from(random_tensor<T>(context, {input[1]}, random, 0.5));
  if (!training) {
    norm->running_mean().copy_from(random_tensor<T>(context, {input[1]}, random, 0.5));
    std::vector<T> var(input[1]);
    for (auto& v : var) v = T(random.uniform(0.5, 2.0));
    norm->running_var().upload(var);
  }
  return check_module<T>("batch_norm", norm, random_tensor<T>(context, input, random), seed, 40, training);
}

template <typename T>
std::vector<GradCheckRow> check_encoder(Context& context, bool batch_norm, double width, const Shape& input,
                                        uint64_t seed, size_t probes) {
  HostRandom random(seed);
  EncoderConfig config;
  config.width_multiplier = width;
  config.conv6_1 = true;
  config.batch_norm = batch_norm;
  auto encoder = std::make_shared<FlowNetEncoder<T>>(context, config);
  encoder->init_default(random);
  return check_module<T>("encoder", encoder, random_tensor<T>(context, input, random), seed, probes);
}

template <typename T>
std::vector<GradCheckRow> check_linear(Context& context, bool leaky, uint64_t seed) {
  HostRandom random(seed);
  auto linear = std::make_shared<Linear<T>>(context, "fc", 7, 5, leaky);
  linear->init_default(random);
  return check_module<T>("linear", linear, random_tensor<T>(context, {4, 7}, random), seed, 40);
}

template <typename T>
std::vector<GradCheckRow> check_head(Context& context, bool standardized, uint64_t seed) {
  HostRandom random(seed);
  auto head = std::make_shared<PoseHead<T>>(context, "fc", 10, 8);
  head->init_default(random);
  // Spreads like the demo data's: metres per frame for translation, hundredths of radians for angles.
  if (standardized) head->set_output_standardization({0.01, -0.002, 0.9, 0.0003, -0.001, 0}, {0.012, 0.003, 0.3, 0.0012, 0.015, 0.002});
  return check_module<T>("head", head, random_tensor<T>(context, {2, 3, 10}, random), seed, 30);
}

template <typename T>
std::vector<GradCheckRow> check_dropout(Context& context, uint64_t seed) {
  HostRandom random(seed);
  auto dropout = std::make_shared<Dropout<T>>(0.4);
  return check_module<T>("dropout", dropout, random_tensor<T>(context, {3, 17}, random), seed, 51);
}

template <typename T>
std::vector<GradCheckRow> check_lstm(Context& context, const LstmConfig& config, Shape input, uint64_t seed) {
  HostRandom random(seed);
  auto lstm = std::make_shared<Lstm<T>>(context, "lstm", config);
  lstm->init_default(random);
  return check_module<T>("lstm", lstm, random_tensor<T>(context, input, random), seed, 10);
}

template <typename Function>
std::function<std::vector<GradCheckRow>(Context&, bool)> both_precisions(Function function) {
  return [function](Context& context, bool use_double) {
    return use_double ? function(context, double()) : function(context, float());
  };
}

}  // namespace

namespace {

// Every convolution case through both algorithms (lib/layers/conv2d.hpp), whichever a shape gets by default.
void add_conv_cases(std::vector<GradCheckCase>& list) {
  struct ConvCase {
    Conv2dShape shape;
    bool leaky;
    Shape input;
  };
  const ConvCase conv_cases[] = {
      {{3, 4, 7, 2, 3}, true, {2, 3, 11, 13}},  // conv1's geometry
      {{4, 5, 5, 2, 2}, true, {3, 4, 9, 10}},   // conv2, conv3
      {{5, 3, 3, 1, 1}, true, {1, 5, 5, 7}},    // conv3_1 ... conv5_1
      {{3, 6, 3, 2, 1}, false, {2, 3, 8, 8}},   // conv6 without activation
      {{2, 3, 1, 1, 0}, true, {2, 2, 3, 4}},    // 1x1
  };
  for (const ConvAlgorithm algorithm : {ConvAlgorithm::kColumns, ConvAlgorithm::kDirect})
    for (const auto& c : conv_cases) {
      const std::string description = fmt::format(
          "{}x{}/{} pad {}, {}->{} ch, input {}{}, {}", c.shape.kernel, c.shape.kernel, c.shape.stride,
          c.shape.padding, c.shape.in_channels, c.shape.out_channels, shape_string(c.input),
          c.leaky ? ", LeakyReLU" : "", name_of(algorithm));
      list.push_back({"conv", description, both_precisions([c, algorithm](Context& context, auto zero) {
                        using T = decltype(zero);
                        return check_conv<T>(context, c.shape, c.leaky, c.input, algorithm, 11 + c.shape.kernel);
                      })});
    }
}

void add_lstm_cases(std::vector<GradCheckCase>& list) {
  struct LstmCase {
    LstmConfig config;
    Shape input;
  };
  const LstmCase lstm_cases[] = {
      {{4, 3, 1, false, 0.0}, {2, 3, 4}},  // one layer, one direction
      {{5, 3, 2, true, 0.3}, {2, 4, 5}},   // the paper's structure, small: 2 layers, bidirectional, dropout
      {{3, 2, 1, true, 0.0}, {1, 1, 3}},   // T = 1
  };
  for (const auto& c : lstm_cases) {
    const std::string description =
        fmt::format("I={} H={} {} layer(s), {}{}, input {}", c.config.input_size, c.config.hidden_size,
                    c.config.layers, c.config.bidirectional ? "bidirectional" : "unidirectional",
                    c.config.dropout > 0 ? fmt::format(", dropout {}", c.config.dropout) : "", shape_string(c.input));
    list.push_back({"lstm", description, both_precisions([c](Context& context, auto zero) {
                      return check_lstm<decltype(zero)>(context, c.config, c.input, 18 + c.config.layers);
                    })});
  }
}

void add_batch_norm_cases(std::vector<GradCheckCase>& list) {
  struct NormCase {
    Shape input;
    bool leaky, training;
  };
  const NormCase norm_cases[] = {
      {{3, 4, 5, 6}, true, true},   // FlowNetS-BN's norm + LeakyReLU, training
      {{3, 4, 5, 6}, false, true},  // without the activation
      {{6, 5}, false, true},        // (N, C): BatchNorm1d's case
      {{3, 4, 5, 6}, true, false},  // evaluation: the running statistics
  };
  for (const auto& c : norm_cases)
    list.push_back({"batch_norm",
                    fmt::format("{} channels, input {}{}, {}", c.input[1], shape_string(c.input),
                                c.leaky ? ", LeakyReLU" : "", c.training ? "training" : "evaluation"),
                    both_precisions([c](Context& context, auto zero) {
                      return check_batch_norm<decltype(zero)>(context, c.input, c.leaky, c.training,
                                                              21 + c.input.size() + c.training);
                    })});
}

// The fused activation, the fully connected layers, the head and dropout.
void add_other_cases(std::vector<GradCheckCase>& list) {
  list.push_back({"bias_leaky_relu", "bias + LeakyReLU(0.1), (3, 5, 4, 3)", both_precisions([](Context& context, auto zero) {
                    return check_bias_leaky_relu<decltype(zero)>(context, 12);
                  })});
  list.push_back({"linear", "7->5, LeakyReLU, input (4, 7)", both_precisions([](Context& context, auto zero) {
                    return check_linear<decltype(zero)>(context, true, 14);
                  })});
  list.push_back({"linear", "7->5, no activation, input (4, 7)", both_precisions([](Context& context, auto zero) {
                    return check_linear<decltype(zero)>(context, false, 15);
                  })});
  list.push_back({"head", "10->8->LeakyReLU->6, input (2, 3, 10)", both_precisions([](Context& context, auto zero) {
                    return check_head<decltype(zero)>(context, false, 16);
                  })});
  list.push_back({"head", "10->8->LeakyReLU->6, standardised output, input (2, 3, 10)",
                  both_precisions([](Context& context, auto zero) {
                    return check_head<decltype(zero)>(context, true, 18);
                  })});
  list.push_back({"dropout", "p = 0.4, (3, 17), replayed mask", both_precisions([](Context& context, auto zero) {
                    return check_dropout<decltype(zero)>(context, 17);
                  })});
}

// At width 1/32 and 96x128, conv6 and conv6_1 see 2x2 maps, so every tap matters (channels 2, 4,
// 8, 8, 16, 16, 16, 16, 32). encoder_small is the same stack at a fraction of the work (width 1/64:
// channels 1, 2, 4, 4, 8, 8, 8, 8, 16; input 64x64, so conv6 sees 1x1; 2 points a tensor), for
// simulators such as Oclgrind, where the full case takes more than 15 minutes. Without batch
// norm: over one window and 1x1 maps its statistics would see a single value.
void add_encoder_cases(std::vector<GradCheckCase>& list) {
  const Shape full = {2, 6, 96, 128}, small = {1, 6, 64, 64};
  list.push_back({"encoder", "FlowNetS + conv6_1, width 1/32, input (2, 6, 96, 128)",
                  both_precisions([full](Context& context, auto zero) {
                    return check_encoder<decltype(zero)>(context, false, 1.0 / 32, full, 13, 6);
                  })});
  list.push_back({"encoder", "FlowNetS-BN + conv6_1 (batch norm, training), width 1/32, input (2, 6, 96, 128)",
                  both_precisions([full](Context& context, auto zero) {
                    return check_encoder<decltype(zero)>(context, true, 1.0 / 32, full, 14, 6);
                  })});
  list.push_back({"encoder_small", "FlowNetS + conv6_1, width 1/64, input (1, 6, 64, 64), 2 points a tensor",
                  both_precisions([small](Context& context, auto zero) {
                    return check_encoder<decltype(zero)>(context, false, 1.0 / 64, small, 15, 2);
                  })});
}

}  // namespace

const std::vector<GradCheckCase>& gradient_check_cases() {
  static const std::vector<GradCheckCase> cases = [] {
    std::vector<GradCheckCase> list;
    add_conv_cases(list);
    add_other_cases(list);
    add_lstm_cases(list);
    add_batch_norm_cases(list);
    add_encoder_cases(list);
    return list;
  }();
  return cases;
}

std::vector<std::string> gradient_check_layers() {
  std::vector<std::string> layers;
  for (const auto& c : gradient_check_cases())
    if (std::find(layers.begin(), layers.end(), c.layer) == layers.end()) layers.push_back(c.layer);
  return layers;
}

bool GradCheckReport::passed() const {
  return !rows.empty() && std::all_of(rows.begin(), rows.end(), [](const auto& r) { return r.second.passed; });
}

std::string GradCheckReport::failure() const {
  size_t failed = 0, conclusive = 0;
  std::string names;
  for (const auto& [c, row] : rows) {
    conclusive += row.conclusive() ? 1 : 0;
    if (!row.passed) {
      ++failed;
      names += fmt::format("\n  {} / {} ({})", row.layer, row.tensor, c->description);
    }
  }
  if (failed) return fmt::format("{} of {} gradient checks FAILED:{}", failed, rows.size(), names);
  if (conclusive == 0)
    return "no gradient check was conclusive: every perturbation crossed a LeakyReLU kink, so nothing was verified "
           "(run in double, on a device with cl_khr_fp64)";
  return "";
}

GradCheckReport run_gradient_checks(Context& context, const std::string& layer, bool force_float) {
  GradCheckReport report;
  report.use_double = context.has_fp64() && !force_float;
  report.fp64_missing = !context.has_fp64() && !force_float;
  for (const auto& c : gradient_check_cases()) {
    if (!layer.empty() && c.layer != layer) continue;
    for (auto& row : c.run(context, report.use_double)) report.rows.emplace_back(&c, row);
  }
  if (report.rows.empty()) {
    std::string known;
    for (const auto& name : gradient_check_layers()) known += (known.empty() ? "" : ", ") + name;
    fail("gradcheck: no check for layer '{}' (known: {})", layer, known);
  }
  return report;
}

std::string format_gradient_report(const GradCheckReport& report) {
  const GradCheckOptions<double> d;
  const GradCheckOptions<float> f;
  std::string out = fmt::format(
      "precision: {}; step h = {:g}; a point passes when |analytic - numeric| <= {:g} * max(|analytic|, |numeric|) + "
      "{:g} + {:g} * eps * sum|r * y| / h (the difference quotient's round-off)\n",
      report.use_double ? "double" : "float", report.use_double ? d.step : f.step,
      report.use_double ? d.relative : f.relative, report.use_double ? d.absolute : f.absolute, kNoiseFactor);
  if (report.fp64_missing) out += "double checks: skipped: the device lacks cl_khr_fp64 (the float checks run)\n";
  size_t problem_width = 7, tensor_width = 6;
  for (const auto& [c, row] : report.rows) {
    problem_width = std::max(problem_width, c->description.size());
    tensor_width = std::max(tensor_width, row.tensor.size());
  }
  out += fmt::format("{:<16} {:<{}} {:<{}} {:>6} {:>7} {:>10} {:>11} {:>11} {:>11}  {}\n", "layer", "problem",
                     problem_width, "tensor", tensor_width, "points", "skipped", "max |grad|", "max abs err",
                     "max rel err", "max allowed", "verdict");
  for (const auto& [c, row] : report.rows)
    out += fmt::format("{:<16} {:<{}} {:<{}} {:>6} {:>7} {:>10.2e} {:>11.3e} {:>11.3e} {:>11.3e}  {}\n", row.layer,
                       c->description, problem_width, row.tensor, tensor_width, row.checked, row.skipped,
                       row.max_gradient, row.max_abs_error, row.max_rel_error, row.max_allowed,
                       !row.passed ? "FAIL" : row.conclusive() ? "ok" : "no point");
  return out;
}

}  // namespace magicvo
