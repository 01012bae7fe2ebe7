// Bi-LSTM, dropout, fully connected layers and gradient clipping against host references.
//
// Tolerances: double runs agree with the double reference to 1e-12 (absolute; LSTM outputs lie in
// (-1, 1)); float runs to 2e-5 absolute: each gate pre-activation is a sum of I + H + 2 products
// of values below ~1, whose float rounding stays under (I + H + 2) * 2^-24 ≈ 1e-6 here, carried
// through at most a few steps of contractions (sigmoid' <= 1/4, tanh' <= 1).
#include <gtest/gtest.h>

#include <cmath>

#include "core/error.hpp"
#include "core/philox.hpp"
#include "layers/dropout.hpp"
#include "layers/linear.hpp"
#include "layers/lstm.hpp"
#include "model/pose_head.hpp"
#include "optim/grad_clip.hpp"
#include "reference_layers.hpp"
#include "test_support.hpp"

namespace magicvo {
namespace {

template <typename T>
std::vector<double> as_double(const std::vector<T>& values) {
  return std::vector<double>(values.begin(), values.end());
}

// Parameter `which` (0 W_ih, 1 W_hh, 2 b_ih, 3 b_hh) of one layer and direction, by its position in
// parameters(), which lists them in PyTorch's order (layer, direction, then those four).
template <typename T>
Parameter<T>& lstm_parameter(Lstm<T>& lstm, size_t layer, size_t direction, size_t which) {
  return *lstm.parameters().at((layer * lstm.directions() + direction) * 4 + which);
}

template <typename T>
std::vector<std::vector<reference::LstmDirectionWeights>> weights_of(Lstm<T>& lstm) {
  std::vector<std::vector<reference::LstmDirectionWeights>> all(lstm.config().layers);
  for (size_t l = 0; l < lstm.config().layers; ++l)
    for (size_t d = 0; d < lstm.directions(); ++d)
      all[l].push_back({as_double(lstm_parameter(lstm, l, d, 0).value.download()),
                        as_double(lstm_parameter(lstm, l, d, 1).value.download()),
                        as_double(lstm_parameter(lstm, l, d, 2).value.download()),
                        as_double(lstm_parameter(lstm, l, d, 3).value.download())});
  return all;
}

struct LstmCase {
  LstmConfig config;
  size_t batch, steps;
};

const LstmCase kLstmCases[] = {
    {{3, 2, 1, false, 0.0}, 1, 1}, {{7, 4, 2, true, 0.0}, 3, 5}, {{5, 6, 1, true, 0.0}, 2, 4},
    {{9, 3, 2, false, 0.0}, 4, 2}, {{6, 5, 2, true, 0.4}, 2, 3}, {{4, 3, 3, true, 0.25}, 1, 6},
};

template <typename T>
void check_lstm_forward(double tolerance) {
  Context& context = testing::device();
  for (const auto& c : kLstmCases) {
    Lstm<T> lstm(context, "lstm", c.config);
    HostRandom random(c.batch * 10 + c.steps);
    lstm.init_default(random);
    const size_t count = c.batch * c.steps * c.config.input_size;
    const auto x_values = testing::random_values<T>(count, 3);
    auto x = Tensor<T>::from_host(context, {c.batch, c.steps, c.config.input_size}, x_values);
    for (bool training : {false, true}) {
      RandomStream device_stream{77, 3}, host_stream{77, 3};
      const auto got = lstm.forward(x, training ? Pass::training_with(device_stream) : Pass::evaluation()).download();
      const auto want = reference::lstm_forward(as_double(x_values), c.batch, c.steps, c.config.input_size,
                                                c.config.hidden_size, c.config.bidirectional, weights_of(lstm),
                                                training ? c.config.dropout : 0.0, &host_stream);
      ASSERT_EQ(got.size(), want.size());
      double worst = 0;
      for (size_t i = 0; i < got.size(); ++i) worst = std::max(worst, std::abs(double(got[i]) - want[i]));
      EXPECT_LE(worst, tolerance) << "B=" << c.batch << " T=" << c.steps << " H=" << c.config.hidden_size
                                  << " layers=" << c.config.layers << " training=" << training;
      EXPECT_EQ(device_stream.offset, host_stream.offset) << "the device and host drew different amounts";
    }
  }
}

TEST(Lstm, ForwardMatchesTheReferenceInDouble) {
  MAGICVO_REQUIRE(testing::device().has_fp64(), "no cl_khr_fp64");
  check_lstm_forward<double>(1e-12);
}

TEST(Lstm, ForwardMatchesTheReferenceInFloat) { check_lstm_forward<float>(2e-5); }

// One weight at 1 and the rest 0 on a 1-unit LSTM with input 1: the output follows by hand from
// the gate order i, f, g, o. With every weight 0, i = f = o = sigmoid(0) = 1/2 and g = tanh(0) = 0.
TEST(Lstm, GateOrderIsIFGO) {
  Context& context = testing::device();
  MAGICVO_REQUIRE(context.has_fp64(), "no cl_khr_fp64 on " << context.info().name);
  const double s0 = 0.5, s1 = 1.0 / (1.0 + std::exp(-1.0)), g1 = std::tanh(1.0);
  auto run = [&](std::vector<double> weight_ih) {
    Lstm<double> lstm(context, "lstm", {1, 1, 1, false, 0.0});
    lstm_parameter(lstm, 0, 0, 0).value.upload(weight_ih);
    for (size_t which = 1; which < 4; ++which) lstm_parameter(lstm, 0, 0, which).value.fill(0.0);
    auto x = Tensor<double>::from_host(context, {1, 2, 1}, {1.0, 1.0});
    return lstm.forward(x, Pass::evaluation()).download();
  };
  MAGICVO_REQUIRE(context.has_fp64(), "no cl_khr_fp64");
  // Only g's weight: g = tanh(1); c1 = i*g = g1/2; h1 = o*tanh(c1); c2 = f*c1 + i*g.
  const double c1 = s0 * g1, c2 = s0 * c1 + s0 * g1;
  auto only_g = run({0, 0, 1, 0});
  EXPECT_NEAR(only_g[0], s0 * std::tanh(c1), 1e-15);
  EXPECT_NEAR(only_g[1], s0 * std::tanh(c2), 1e-15);
  // Only i's weight: g stays 0, so nothing is ever written to the cell.
  for (auto v : run({1, 0, 0, 0})) EXPECT_EQ(v, 0.0);
  for (auto v : run({0, 1, 0, 0})) EXPECT_EQ(v, 0.0);  // only f's
  for (auto v : run({0, 0, 0, 1})) EXPECT_EQ(v, 0.0);  // only o's
  // g with each other gate, telling i, f and o apart:
  auto with_i = run({1, 0, 1, 0});  // i = sigmoid(1): c1 = s1*g1
  EXPECT_NEAR(with_i[0], s0 * std::tanh(s1 * g1), 1e-15);
  auto with_f = run({0, 1, 1, 0});  // f = sigmoid(1) matters only from the second step
  EXPECT_NEAR(with_f[0], s0 * std::tanh(c1), 1e-15);
  EXPECT_NEAR(with_f[1], s0 * std::tanh(s1 * c1 + s0 * g1), 1e-15);
  auto with_o = run({0, 0, 1, 1});  // o = sigmoid(1)
  EXPECT_NEAR(with_o[0], s1 * std::tanh(c1), 1e-15);
}

TEST(Lstm, PyTorchParameterNamesAndShapes) {
  Lstm<float> lstm(testing::device(), "lstm", {30, 10, 2, true, 0.5});
  const auto parameters = lstm.parameters();
  const char* expected[] = {"lstm.weight_ih_l0", "lstm.weight_hh_l0", "lstm.bias_ih_l0", "lstm.bias_hh_l0",
                            "lstm.weight_ih_l0_reverse", "lstm.weight_hh_l0_reverse", "lstm.bias_ih_l0_reverse",
                            "lstm.bias_hh_l0_reverse", "lstm.weight_ih_l1", "lstm.weight_hh_l1", "lstm.bias_ih_l1",
                            "lstm.bias_hh_l1", "lstm.weight_ih_l1_reverse", "lstm.weight_hh_l1_reverse",
                            "lstm.bias_ih_l1_reverse", "lstm.bias_hh_l1_reverse"};
  ASSERT_EQ(parameters.size(), 16u);
  for (size_t i = 0; i < 16; ++i) EXPECT_EQ(parameters[i]->name, expected[i]);
  EXPECT_EQ(parameters[0]->value.shape(), (Shape{40, 30}));
  EXPECT_EQ(parameters[1]->value.shape(), (Shape{40, 10}));
  EXPECT_EQ(parameters[8]->value.shape(), (Shape{40, 20}));  // layer 1 reads both directions
  EXPECT_EQ(parameters[3]->value.shape(), (Shape{40}));
}

TEST(Lstm, ForwardAndBackwardAreBitwiseRepeatable) {
  Context& context = testing::device();
  Lstm<float> lstm(context, "lstm", {16, 8, 2, true, 0.5});
  HostRandom random(4);
  lstm.init_default(random);
  auto x = Tensor<float>::from_host(context, {3, 5, 16}, testing::random_values<float>(240, 6));
  auto dy = Tensor<float>::from_host(context, {3, 5, 16}, testing::random_values<float>(240, 7));
  Tensor<float> dx(context, {3, 5, 16});
  auto run = [&] {
    for (auto* p : lstm.parameters()) p->grad.fill(0.0f);
    RandomStream stream{9, 0};
    std::vector<std::vector<float>> all = {lstm.forward(x, Pass::training_with(stream)).download()};
    lstm.backward(dy, &dx);
    all.push_back(dx.download());
    for (auto* p : lstm.parameters()) all.push_back(p->grad.download());
    return all;
  };
  EXPECT_EQ(run(), run());
}

TEST(Lstm, BadInputIsNamed) {
  Lstm<float> lstm(testing::device(), "lstm", {4, 3, 1, true, 0.0});
  Tensor<float> wrong(testing::device(), {2, 3, 5});
  try {
    lstm.forward(wrong, Pass::evaluation());
    FAIL() << "wrong input size accepted";
  } catch (const Error& error) {
    EXPECT_NE(std::string(error.what()).find("(B, T, 4)"), std::string::npos) << error.what();
  }
}

// Random123's known-answer vectors for Philox4x32-10.
TEST(Philox, KnownAnswers) {
  EXPECT_EQ(philox4x32_10({0, 0, 0, 0}, {0, 0}),
            (std::array<uint32_t, 4>{0x6627e8d5u, 0xe169c58du, 0xbc57ac4cu, 0x9b00dbd8u}));
  EXPECT_EQ(philox4x32_10({0xffffffffu, 0xffffffffu, 0xffffffffu, 0xffffffffu}, {0xffffffffu, 0xffffffffu}),
            (std::array<uint32_t, 4>{0x408f276du, 0x41c83b0eu, 0xa20bc7c6u, 0x6d5451fdu}));
  EXPECT_EQ(philox4x32_10({0x243f6a88u, 0x85a308d3u, 0x13198a2eu, 0x03707344u}, {0xa4093822u, 0x299f31d0u}),
            (std::array<uint32_t, 4>{0xd16cfe09u, 0x94fdccebu, 0x5001e420u, 0x24126ea1u}));
}

TEST(Dropout, MaskMatchesTheHostGeneratorAndKeptFractionIsWithinBounds) {
  Context& context = testing::device();
  const size_t n = 1 << 20;
  const double p = 0.3;
  auto x = Tensor<float>::from_host(context, {n}, std::vector<float>(n, 2.0f));
  Tensor<float> y(context, {n});
  Dropout<float>::apply(x, y, p, 1234, 77);
  const auto values = y.download();
  size_t kept = 0;
  for (size_t i = 0; i < n; ++i) {
    const bool keep = philox_uniform(1234, 77, i) >= float(p);
    ASSERT_EQ(values[i], keep ? float(2.0 / (1.0 - p)) : 0.0f) << "element " << i;
    kept += keep;
  }
  // Kept fraction: binomial(n, 0.7); 6 standard deviations is a bound a correct generator misses
  // with probability 2e-9.
  const double fraction = double(kept) / n, sigma = std::sqrt(p * (1 - p) / n);
  EXPECT_NEAR(fraction, 1 - p, 6 * sigma);
}

TEST(Dropout, SameSeedAndOffsetSameMaskOtherOffsetOtherMask) {
  Context& context = testing::device();
  const size_t n = 100000;
  auto x = Tensor<float>::from_host(context, {n}, std::vector<float>(n, 1.0f));
  Tensor<float> a(context, {n}), b(context, {n}), c(context, {n});
  Dropout<float>::apply(x, a, 0.5, 5, 1000);
  Dropout<float>::apply(x, b, 0.5, 5, 1000);
  Dropout<float>::apply(x, c, 0.5, 5, 1000 + (n + 3) / 4);  // the next, non-overlapping draw
  const auto va = a.download(), vb = b.download(), vc = c.download();
  EXPECT_EQ(va, vb);
  size_t agree = 0;
  for (size_t i = 0; i < n; ++i) agree += (va[i] == 0) == (vc[i] == 0);
  // Independent masks agree on about half the elements (sd 0.0016); identical ones on all.
  EXPECT_NEAR(double(agree) / n, 0.5, 0.01);
}

TEST(Dropout, BackwardUsesTheSameMaskAndEvalIsIdentity) {
  Context& context = testing::device();
  const size_t n = 5000;
  const auto x_values = testing::random_values<float>(n, 1, 0.5f, 1.5f);  // never zero
  auto x = Tensor<float>::from_host(context, {n}, x_values);
  Tensor<float> dx(context, {n});
  auto dy = Tensor<float>::from_host(context, {n}, std::vector<float>(n, 3.0f));
  Dropout<float> dropout(0.6);
  RandomStream stream{42, 10};
  const auto yv = dropout.forward(x, Pass::training_with(stream)).download();
  EXPECT_EQ(stream.offset, 10u + (n + 3) / 4);  // the draw advanced the stream past itself
  dropout.backward(dy, &dx);
  const auto dxv = dx.download();
  for (size_t i = 0; i < n; ++i) {
    if (yv[i] == 0.0f) {
      EXPECT_EQ(dxv[i], 0.0f) << i;
    } else {
      EXPECT_FLOAT_EQ(yv[i], x_values[i] / 0.4f) << i;
      EXPECT_FLOAT_EQ(dxv[i], 3.0f / 0.4f) << i;
    }
  }
  EXPECT_EQ(dropout.forward(x, Pass::evaluation()).download(), x_values);  // evaluation: identity, no draw
  EXPECT_EQ(stream.offset, 10u + (n + 3) / 4);
  EXPECT_THROW(Dropout<float>(1.0), Error);
}

TEST(Linear, ForwardAndBackwardMatchTheHost) {
  Context& context = testing::device();
  Linear<float> linear(context, "fc.0", 13, 6, true);
  HostRandom random(3);
  linear.init_default(random);
  const auto xv = testing::random_values<float>(5 * 13, 1);
  const auto dyv = testing::random_values<float>(5 * 6, 2);
  auto x = Tensor<float>::from_host(context, {5, 13}, xv);
  Tensor<float> dx(context, {5, 13});
  const Tensor<float>& y = linear.forward(x, Pass::evaluation());
  auto dy = Tensor<float>::from_host(context, {5, 6}, dyv);
  linear.backward(dy, &dx);
  const auto w = linear.weight().value.download(), b = linear.bias().value.download();
  const auto yv = y.download(), dxv = dx.download(), dw = linear.weight().grad.download(),
             db = linear.bias().grad.download();
  std::vector<double> want_dx(5 * 13, 0.0), want_dw(6 * 13, 0.0), want_db(6, 0.0);
  for (size_t n = 0; n < 5; ++n)
    for (size_t o = 0; o < 6; ++o) {
      double z = b[o];
      for (size_t i = 0; i < 13; ++i) z += double(w[o * 13 + i]) * xv[n * 13 + i];
      EXPECT_NEAR(yv[n * 6 + o], z < 0 ? 0.1 * z : z, 1e-5);
      const double dz = dyv[n * 6 + o] * (yv[n * 6 + o] > 0 ? 1.0 : 0.1);
      want_db[o] += dz;
      for (size_t i = 0; i < 13; ++i) {
        want_dw[o * 13 + i] += dz * xv[n * 13 + i];
        want_dx[n * 13 + i] += dz * w[o * 13 + i];
      }
    }
  for (size_t i = 0; i < want_dx.size(); ++i) EXPECT_NEAR(dxv[i], want_dx[i], 1e-5);
  for (size_t i = 0; i < want_dw.size(); ++i) EXPECT_NEAR(dw[i], want_dw[i], 1e-5);
  for (size_t i = 0; i < want_db.size(); ++i) EXPECT_NEAR(db[i], want_db[i], 1e-5);
}

TEST(PoseHead, NamesAndShapes) {
  PoseHead<float> head(testing::device(), "fc", 2000, 128);
  const auto parameters = head.parameters();
  ASSERT_EQ(parameters.size(), 4u);
  EXPECT_EQ(parameters[0]->name, "fc.0.weight");
  EXPECT_EQ(parameters[0]->value.shape(), (Shape{128, 2000}));
  EXPECT_EQ(parameters[2]->name, "fc.2.weight");
  EXPECT_EQ(parameters[2]->value.shape(), (Shape{6, 128}));
  EXPECT_EQ(parameters[3]->name, "fc.2.bias");
}

TEST(GradClip, NormMatchesTheHostAndClippingScalesToMaxNorm) {
  Context& context = testing::device();
  Lstm<float> lstm(context, "lstm", {7, 5, 1, true, 0.0});
  Linear<float> fc(context, "fc.0", 10, 3, false);
  ParameterList<float> all = lstm.parameters();
  for (auto* p : fc.parameters()) all.push_back(p);
  double host_sum = 0;
  uint32_t seed = 1;
  for (auto* p : all) {
    const auto values = testing::random_values<float>(p->grad.numel(), seed++);
    p->grad.upload(values);
    for (float v : values) host_sum += double(v) * v;
  }
  const double norm = global_grad_norm(all);
  EXPECT_NEAR(norm, std::sqrt(host_sum), 1e-5 * std::sqrt(host_sum));
  EXPECT_EQ(global_grad_norm(all), norm);  // deterministic

  const ParameterList<float> lstm_only = parameters_with_prefix(all, "lstm.");
  EXPECT_EQ(lstm_only.size(), 8u);
  const auto fc_before = fc.weight().grad.download();
  const double lstm_norm = global_grad_norm(lstm_only);
  EXPECT_EQ(clip_grad_norm(lstm_only, 0.5), lstm_norm);
  EXPECT_NEAR(global_grad_norm(lstm_only), 0.5, 1e-5);
  EXPECT_EQ(fc.weight().grad.download(), fc_before) << "clipping the LSTM touched another parameter";
  const double clipped = global_grad_norm(lstm_only);
  clip_grad_norm(lstm_only, 10.0);  // below max_norm: untouched
  EXPECT_EQ(global_grad_norm(lstm_only), clipped);
  EXPECT_THROW(parameters_with_prefix(all, "encoder."), Error);
}

TEST(GradClip, SumOfSquaresOfLargeTensorMatchesTheHost) {
  Context& context = testing::device();
  const size_t n = 3'000'001;  // more elements than one pass of the 256 work-groups covers
  const auto values = testing::random_values<float>(n, 3);
  auto tensor = Tensor<float>::from_host(context, {n}, values);
  double host = 0;
  for (float v : values) host += double(v) * v;
  EXPECT_NEAR(sum_of_squares(tensor), host, 1e-5 * host);
  EXPECT_NEAR(sum_of_squares(tensor.view(1, {10})), [&] {
    double s = 0;
    for (size_t i = 1; i <= 10; ++i) s += double(values[i]) * values[i];
    return s;
  }(), 1e-6);
}

}  // namespace
}  // namespace magicvo
