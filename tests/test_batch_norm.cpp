// Batch norm (lib/layers/batch_norm.hpp) against the host reference of its definition: forward in
// training and evaluation, the running statistics' update, and backward against central
// differences of that reference (so the device's backward formula is checked by something that
// does not share it). Then the FlowNetS-BN encoder's names and its one-image refusal.
//
// Tolerances: double runs agree to 1e-12 (values of order 1, sums over at most 90 elements); the
// host differences use h = 1e-6 on a smooth function (no kink: the activation is off there), exact
// to about 1e-9, compared at 1e-7.
#include <gtest/gtest.h>

#include <cmath>

#include "layers/activation.hpp"
#include "layers/batch_norm.hpp"
#include "model/flownet_encoder.hpp"
#include "reference_layers.hpp"
#include "test_support.hpp"

namespace magicvo {
namespace {

struct Problem {
  size_t batch = 3, channels = 4, inner = 10;
  std::vector<double> x, gamma, beta, running_mean, running_var;
  Problem() {
    x = testing::random_values<double>(batch * channels * inner, 1, -2.0, 3.0);
    gamma = testing::random_values<double>(channels, 2, 0.5, 1.5);
    beta = testing::random_values<double>(channels, 3);
    running_mean = testing::random_values<double>(channels, 4);
    running_var = testing::random_values<double>(channels, 5, 0.5, 2.0);
  }
  Shape shape() const { return {batch, channels, 2, inner / 2}; }
  std::vector<double> reference(bool training, double slope, const std::vector<double>& at_x,
                                const std::vector<double>& at_gamma, const std::vector<double>& at_beta) const {
    return reference::batch_norm_forward(at_x, batch, channels, inner, at_gamma, at_beta, BatchNorm<double>::kDefaultEps,
                                         training, running_mean, running_var, slope);
  }
};

void expect_near_all(const std::vector<double>& got, const std::vector<double>& want, double tolerance,
                     const std::string& what) {
  ASSERT_EQ(got.size(), want.size()) << what;
  for (size_t i = 0; i < got.size(); ++i) EXPECT_NEAR(got[i], want[i], tolerance) << what << " element " << i;
}

std::unique_ptr<BatchNorm<double>> make_norm(const Problem& p, bool leaky) {
  auto norm = std::make_unique<BatchNorm<double>>(testing::device(), "bn", p.channels, leaky);
  norm->weight().value.upload(p.gamma);
  norm->bias().value.upload(p.beta);
  norm->running_mean().upload(p.running_mean);
  norm->running_var().upload(p.running_var);
  return norm;
}

TEST(BatchNorm, ForwardAndRunningStatisticsFollowTheDefinition) {
  Context& context = testing::device();
  MAGICVO_REQUIRE(context.has_fp64(), "no cl_khr_fp64");
  const Problem p;
  auto x = Tensor<double>::from_host(context, p.shape(), p.x);
  for (const bool leaky : {false, true}) {
    const double slope = leaky ? kLeakyReluSlope : 0.0;
    auto norm = make_norm(p, leaky);
    RandomStream stream;
    std::vector<double> mean, var;
    const auto want = reference::batch_norm_forward(p.x, p.batch, p.channels, p.inner, p.gamma, p.beta,
                                                    BatchNorm<double>::kDefaultEps, true, p.running_mean,
                                                    p.running_var, slope, &mean, &var);
    expect_near_all(norm->forward(x, Pass::training_with(stream)).download(), want, 1e-12, "training forward");
    // PyTorch's update: running = (1 - m) running + m batch, the variance unbiased (n / (n - 1)).
    const double m = BatchNorm<double>::kDefaultMomentum, n = double(p.batch * p.inner);
    std::vector<double> want_mean(p.channels), want_var(p.channels);
    for (size_t c = 0; c < p.channels; ++c) {
      want_mean[c] = (1 - m) * p.running_mean[c] + m * mean[c];
      want_var[c] = (1 - m) * p.running_var[c] + m * var[c] * n / (n - 1);
    }
    expect_near_all(norm->running_mean().download(), want_mean, 1e-12, "running mean");
    expect_near_all(norm->running_var().download(), want_var, 1e-12, "running var");

    auto eval_norm = make_norm(p, leaky);
    expect_near_all(eval_norm->forward(x, Pass::evaluation()).download(), p.reference(false, slope, p.x, p.gamma, p.beta),
                    1e-12, "evaluation forward");
    EXPECT_EQ(eval_norm->running_mean().download(), p.running_mean) << "evaluation moved the running mean";
  }
}

// d/dtheta of sum_i r_i y_i(theta), by central differences of the host reference.
std::vector<double> numeric_gradient(const std::function<std::vector<double>(const std::vector<double>&)>& f,
                                     std::vector<double> theta, const std::vector<double>& r) {
  const double h = 1e-6;
  std::vector<double> gradient(theta.size());
  auto loss = [&](const std::vector<double>& at) {
    const auto y = f(at);
    double sum = 0;
    for (size_t i = 0; i < y.size(); ++i) sum += r[i] * y[i];
    return sum;
  };
  for (size_t j = 0; j < theta.size(); ++j) {
    const double saved = theta[j];
    theta[j] = saved + h;
    const double plus = loss(theta);
    theta[j] = saved - h;
    const double minus = loss(theta);
    theta[j] = saved;
    gradient[j] = (plus - minus) / (2 * h);
  }
  return gradient;
}

TEST(BatchNorm, BackwardMatchesDifferencesOfTheDefinitionInTrainingAndEvaluation) {
  Context& context = testing::device();
  MAGICVO_REQUIRE(context.has_fp64(), "no cl_khr_fp64");
  const Problem p;
  auto x = Tensor<double>::from_host(context, p.shape(), p.x);
  const auto r = testing::random_values<double>(p.x.size(), 9);
  for (const bool training : {true, false}) {
    SCOPED_TRACE(training ? "training" : "evaluation");
    auto norm = make_norm(p, false);
    RandomStream stream;
    norm->forward(x, training ? Pass::training_with(stream) : Pass::evaluation());
    norm->weight().grad.fill(0.5);  // gradients accumulate: the check subtracts what was there
    norm->bias().grad.fill(0.0);
    auto dy = Tensor<double>::from_host(context, p.shape(), r);
    Tensor<double> dx(context, p.shape());
    norm->backward(dy, &dx);
    const auto want_dx = numeric_gradient([&](const auto& at) { return p.reference(training, 0, at, p.gamma, p.beta); }, p.x, r);
    const auto want_dgamma = numeric_gradient([&](const auto& at) { return p.reference(training, 0, p.x, at, p.beta); }, p.gamma, r);
    const auto want_dbeta = numeric_gradient([&](const auto& at) { return p.reference(training, 0, p.x, p.gamma, at); }, p.beta, r);
    expect_near_all(dx.download(), want_dx, 1e-7, "dx");
    auto dgamma = norm->weight().grad.download();
    for (auto& g : dgamma) g -= 0.5;
    expect_near_all(dgamma, want_dgamma, 1e-7, "dgamma");
    expect_near_all(norm->bias().grad.download(), want_dbeta, 1e-7, "dbeta");
  }
}

TEST(BatchNorm, FloatRunsAreBitwiseRepeatableAndBadInputIsNamed) {
  Context& context = testing::device();
  BatchNorm<float> norm(context, "conv2.1", 8, true);
  const Shape shape = {5, 8, 7, 9};
  auto x = Tensor<float>::from_host(context, shape, testing::random_values<float>(element_count(shape), 3));
  auto run = [&] {
    HostRandom unused(0);
    norm.init_default(unused);  // the running statistics back to 0 and 1
    for (auto* q : norm.parameters()) q->grad.fill(0.0f);
    RandomStream stream;
    std::vector<std::vector<float>> all = {norm.forward(x, Pass::training_with(stream)).download()};
    auto dy = Tensor<float>::from_host(context, shape, testing::random_values<float>(element_count(shape), 4));
    Tensor<float> dx(context, shape);
    norm.backward(dy, &dx);
    all.push_back(dx.download());
    for (auto& s : norm.state()) all.push_back(s.value->download());
    for (auto* q : norm.parameters()) all.push_back(q->grad.download());
    return all;
  };
  EXPECT_EQ(run(), run());
  Tensor<float> wrong(context, {5, 7, 3});
  EXPECT_NE(testing::error_of([&] { norm.forward(wrong, Pass::evaluation()); }).find("batch norm 'conv2.1': input must be (N >= 1, 8, ...)"),
            std::string::npos);
  Tensor<float> one_value(context, {1, 8});
  RandomStream stream;
  EXPECT_NE(testing::error_of([&] { norm.forward(one_value, Pass::training_with(stream)); }).find("more than one value per channel"),
            std::string::npos);
}

// FlowNetPytorch's FlowNetS-BN layout: conv(bias=False) as "<layer>.0", BatchNorm2d as "<layer>.1".
TEST(BatchNorm, TheFlowNetSBnEncoderNamesItsStateAsPyTorchDoes) {
  EncoderConfig config;
  config.width_multiplier = 0.125;
  config.batch_norm = true;
  FlowNetEncoder<float> encoder(testing::device(), config);
  const auto state = encoder.state();
  ASSERT_EQ(state.size(), 9u * 5);  // conv weight; norm weight, bias, running mean, running var
  const char* first[] = {"conv1.0.weight", "conv1.1.weight", "conv1.1.bias", "conv1.1.running_mean",
                         "conv1.1.running_var"};
  for (size_t i = 0; i < 5; ++i) EXPECT_EQ(state[i].name, first[i]);
  EXPECT_FALSE(state[3].trainable());
  EXPECT_EQ(encoder.parameters().size(), 9u * 3);
  EXPECT_EQ(encoder.buffers().size(), 9u * 2);
  EXPECT_EQ(state.back().name, "conv6.1.running_var");
}

}  // namespace
}  // namespace magicvo
