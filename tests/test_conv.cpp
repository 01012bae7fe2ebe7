// Convolution, bias + LeakyReLU and the FlowNetS encoder on the device against the host reference
// (reference/reference_layers, direct loops in double precision).
//
// Tolerances. Double: 1e-12 relative to the magnitude below (the sums are short). Float: each
// output is a sum of `terms` products; it may differ from the exact value by at most
// (terms + 2) * 2^-24 * magnitude, where magnitude is the same sum over absolute values (the
// dot-product error bound). The reference backward pass is fed the device's own forward output, so
// an element sitting on the LeakyReLU kink takes the same branch on both sides.
#include <gtest/gtest.h>

#include <cmath>
#include <limits>

#include "core/error.hpp"
#include "layers/activation.hpp"
#include "layers/conv2d.hpp"
#include "model/flownet_encoder.hpp"
#include "reference_layers.hpp"
#include "test_support.hpp"

namespace magicvo {
namespace {

using reference::Array4;

template <typename T>
std::vector<double> as_double(const std::vector<T>& values) {
  return std::vector<double>(values.begin(), values.end());
}

template <typename T>
std::vector<T> as(const std::vector<double>& values) {
  return std::vector<T>(values.begin(), values.end());
}

std::vector<double> absolute(std::vector<double> values) {
  for (auto& v : values) v = std::abs(v);
  return values;
}

Array4 absolute(Array4 a) {
  a.data = absolute(std::move(a.data));
  return a;
}

template <typename T>
double tolerance_factor(size_t terms) {
  if (std::is_same_v<T, double>) return 1e-12;
  return (terms + 2) * std::numeric_limits<float>::epsilon() / 2;
}

// Every |got - want| <= factor * magnitude (+ the smallest normal, for exact zeros).
void expect_close(const std::vector<double>& got, const std::vector<double>& want, const std::vector<double>& magnitude,
                  double factor, const std::string& what) {
  ASSERT_EQ(got.size(), want.size()) << what;
  double worst = 0;
  size_t worst_index = 0;
  for (size_t i = 0; i < got.size(); ++i) {
    const double ratio = std::abs(got[i] - want[i]) / (factor * magnitude[i] + 1e-30);
    if (ratio > worst) worst = ratio, worst_index = i;
  }
  EXPECT_LE(worst, 1.0) << what << ": element " << worst_index << " got " << got[worst_index] << " want "
                        << want[worst_index];
}

struct ConvCase {
  Conv2dShape shape;
  bool leaky;
  size_t batch, height, width;
  bool bias = true;  // FlowNetS-BN's convolutions have none (the batch norm's beta stands for it)
};

// Odd sizes, stride 1 and 2, batch 1 and 3, every kernel size of the encoder.
const ConvCase kConvCases[] = {
    {{3, 4, 7, 2, 3}, true, 1, 11, 13},  {{3, 4, 7, 2, 3}, true, 3, 16, 21}, {{4, 5, 5, 2, 2}, true, 3, 9, 10},
    {{5, 3, 3, 1, 1}, true, 1, 5, 7},    {{5, 3, 3, 1, 1}, false, 3, 6, 3},  {{3, 6, 3, 2, 1}, false, 1, 8, 8},
    {{2, 3, 1, 1, 0}, true, 3, 3, 4},    {{6, 8, 3, 2, 1}, true, 2, 1, 1},   {{2, 2, 5, 1, 0}, true, 1, 7, 9},  {{3, 16, 7, 2, 3}, true, 3, 12, 29},
    {{2, 12, 5, 2, 2}, false, 1, 9, 11},
    // FlowNetS-BN's: no bias, no activation; conv5_1's 3x3 on 2x4 maps, and a strided one.
    {{32, 32, 3, 1, 1}, false, 6, 2, 4, false}, {{32, 64, 3, 2, 1}, false, 6, 2, 4, false},
    {{4, 8, 5, 2, 2}, false, 3, 9, 10, false},
    // Rows wide enough for the kernels' vector paths (16 outputs inside the image: im2col's loads,
    // col2im's whole runs and stride-1 store, the layout swap), beside their scalar edges.
    {{3, 4, 3, 1, 1}, true, 2, 5, 37},  {{3, 4, 5, 2, 2}, true, 2, 6, 70},  {{2, 3, 7, 2, 3}, false, 1, 4, 75},
};

// Both ways of computing forward and the weight gradient, whatever a shape would get by default.
constexpr ConvAlgorithm kAlgorithms[] = {ConvAlgorithm::kColumns, ConvAlgorithm::kDirect};


// images_per_gemm: 0 gives the workspace for the whole batch at once; 2 with a batch of 3 makes
// the layer go through in chunks of 2 and 1.
template <typename T>
void check_conv_case(const ConvCase& c, ConvAlgorithm algorithm, size_t images_per_gemm = 0) {
  Context& context = testing::device();
  const Conv2dShape& s = c.shape;
  HostRandom random(42 + s.kernel * 10 + c.batch);
  Conv2d<T> conv(context, "conv", s, c.leaky, c.bias);
  conv.set_algorithm(algorithm);
  conv.init_default(random);
  const Shape input = {c.batch, s.in_channels, c.height, c.width};
  const auto x_values = testing::random_values<T>(element_count(input), 3 + c.batch);
  auto x = Tensor<T>::from_host(context, input, x_values);
  if (images_per_gemm) conv.set_workspace_limit(images_per_gemm * conv.workspace_elements(1, c.height, c.width));
  const Tensor<T>& y = conv.forward(x, Pass::evaluation());

  Array4 xr(c.batch, s.in_channels, c.height, c.width);
  xr.data = as_double(x_values);
  const auto weight = as_double(conv.weight().value.download());
  const auto bias = c.bias ? as_double(conv.bias().value.download()) : std::vector<double>(s.out_channels, 0.0);
  const Array4 want = reference::conv2d_forward(xr, weight, bias, s, c.leaky, kLeakyReluSlope);
  const Array4 magnitude = reference::conv2d_forward(absolute(xr), absolute(weight), absolute(bias), s, false, 0);
  const std::string label = s.to_string() + " " + name_of(algorithm) + " batch " + std::to_string(c.batch) +
                            (images_per_gemm ? " in chunks of " + std::to_string(images_per_gemm) : "");
  const auto y_values = as_double(y.download());
  expect_close(y_values, want.data, magnitude.data, tolerance_factor<T>(s.col_rows()), label + " forward");

  // Backward against the reference, fed the device's y for the activation branch.
  const auto dy_values = testing::random_values<T>(y.numel(), 99);
  auto dy = Tensor<T>::from_host(context, y.shape(), dy_values);
  Tensor<T> dx(context, input);
  conv.weight().grad.fill(T(0));
  if (c.bias) conv.bias().grad.fill(T(0));
  conv.backward(dy, &dx);
  Array4 yr(want.n, want.c, want.h, want.w), dyr(want.n, want.c, want.h, want.w);
  yr.data = y_values;
  dyr.data = as_double(dy_values);
  const auto grads = reference::conv2d_backward(xr, weight, yr, dyr, s, c.leaky, kLeakyReluSlope);
  Array4 ones = yr;
  for (auto& v : ones.data) v = 1.0;  // every element above the kink: magnitudes without the slope
  const auto bound = reference::conv2d_backward(absolute(xr), absolute(weight), ones, absolute(dyr), s, false, 0);
  const size_t terms = std::max(c.batch * want.h * want.w, s.out_channels * s.kernel * s.kernel);
  expect_close(as_double(dx.download()), grads.dx.data, bound.dx.data, tolerance_factor<T>(terms), label + " dx");
  expect_close(as_double(conv.weight().grad.download()), grads.dweight, bound.dweight, tolerance_factor<T>(terms),
               label + " dweight");
  if (c.bias)
    expect_close(as_double(conv.bias().grad.download()), grads.dbias, bound.dbias, tolerance_factor<T>(terms),
                 label + " dbias");
}

TEST(Conv2d, ForwardAndBackwardMatchTheReferenceInFloat) {
  for (const ConvAlgorithm algorithm : kAlgorithms) {
    for (const auto& c : kConvCases) check_conv_case<float>(c, algorithm);
    for (const auto& c : kConvCases)
      if (c.batch == 3) check_conv_case<float>(c, algorithm, 2);
  }
}

TEST(Conv2d, ForwardAndBackwardMatchTheReferenceInDouble) {
  MAGICVO_REQUIRE(testing::device().has_fp64(), "no cl_khr_fp64");
  for (const ConvAlgorithm algorithm : kAlgorithms) {
    for (const auto& c : kConvCases) check_conv_case<double>(c, algorithm);
    for (const auto& c : kConvCases)
      if (c.batch == 3) check_conv_case<double>(c, algorithm, 2);
  }
}

TEST(Conv2d, GradientsAccumulateAndInputGradientIsOptional) {
  for (const ConvAlgorithm algorithm : kAlgorithms) {
  SCOPED_TRACE(name_of(algorithm));
  Context& context = testing::device();
  HostRandom random(5);
  Conv2d<float> conv(context, "conv", {2, 3, 3, 1, 1}, true);
  conv.set_algorithm(algorithm);
  conv.init_default(random);
  auto x = Tensor<float>::from_host(context, {2, 2, 5, 5}, testing::random_values<float>(100, 1));
  const Tensor<float>& y = conv.forward(x, Pass::evaluation());
  const auto dy_values = testing::random_values<float>(y.numel(), 2);
  auto run_backward = [&](Tensor<float>* dx) {
    auto dy = Tensor<float>::from_host(context, y.shape(), dy_values);
    conv.backward(dy, dx);
  };
  run_backward(nullptr);
  const auto once = conv.weight().grad.download();
  const auto bias_once = conv.bias().grad.download();
  Tensor<float> dx(context, x.shape());
  run_backward(&dx);
  const auto twice = conv.weight().grad.download();
  const auto bias_twice = conv.bias().grad.download();
  for (size_t i = 0; i < once.size(); ++i) EXPECT_FLOAT_EQ(twice[i], 2 * once[i]);
  for (size_t i = 0; i < bias_once.size(); ++i) EXPECT_FLOAT_EQ(bias_twice[i], 2 * bias_once[i]);
  }
}

TEST(Conv2d, BadShapesAreNamed) {
  Context& context = testing::device();
  Conv2d<float> conv(context, "conv4.0", {3, 4, 3, 2, 1}, true);
  try {
    conv.output_shape({1, 5, 8, 8});
    FAIL() << "wrong channel count accepted";
  } catch (const Error& error) {
    EXPECT_NE(std::string(error.what()).find("conv4.0"), std::string::npos) << error.what();
  }
}

TEST(FlowNetEncoder, PaperSizeShapesAndPyTorchNames) {
  Context& context = testing::device();
  FlowNetEncoder<float> encoder(context, EncoderConfig{});
  const Shape out = encoder.output_shape({1, 6, 192, 640});
  EXPECT_EQ(out, (Shape{1, 1024, 3, 10}));
  EXPECT_EQ(encoder.feature_size(192, 640), 30720u);  // the paper's Bi-LSTM input
  const auto parameters = encoder.parameters();
  ASSERT_EQ(parameters.size(), 18u);
  EXPECT_EQ(parameters[0]->name, "conv1.0.weight");
  EXPECT_EQ(parameters[0]->value.shape(), (Shape{64, 6, 7, 7}));
  EXPECT_EQ(parameters[1]->name, "conv1.0.bias");
  EXPECT_EQ(parameters[6]->name, "conv3_1.0.weight");
  EXPECT_EQ(parameters[17]->name, "conv6.0.bias");
  EXPECT_EQ(parameters[16]->value.shape(), (Shape{1024, 512, 3, 3}));
  size_t count = 0, expected = 0;
  for (auto* p : parameters) count += p->value.numel();
  // Table 1: (in, out, kernel) of conv1 ... conv6; weights I*O*K*K plus O biases each.
  const size_t table[9][3] = {{6, 64, 7},    {64, 128, 5},  {128, 256, 5}, {256, 256, 3}, {256, 512, 3},
                              {512, 512, 3}, {512, 512, 3}, {512, 512, 3}, {512, 1024, 3}};
  for (const auto& row : table) expected += row[0] * row[1] * row[2] * row[2] + row[1];
  EXPECT_EQ(count, expected);

  EncoderConfig narrow;
  narrow.width_multiplier = 0.25;
  narrow.conv6_1 = true;
  FlowNetEncoder<float> small(context, narrow);
  EXPECT_EQ(small.layer_count(), 10u);
  EXPECT_EQ(small.layer_name(9), "conv6_1");
  EXPECT_EQ(small.output_shape({2, 6, 64, 160}), (Shape{2, 256, 1, 3}));
}

// The whole encoder against the reference layers chained on the host.
TEST(FlowNetEncoder, ForwardMatchesChainedReferenceAndIsBitwiseRepeatable) {
  Context& context = testing::device();
  MAGICVO_REQUIRE(context.has_fp64(), "no cl_khr_fp64");
  EncoderConfig config;
  config.width_multiplier = 1.0 / 16;
  FlowNetEncoder<double> encoder(context, config);
  HostRandom random(3);
  encoder.init_default(random);
  const Shape input = {2, 6, 70, 90};
  const auto x_values = testing::random_values<double>(element_count(input), 8);
  auto x = Tensor<double>::from_host(context, input, x_values);
  const auto first = encoder.forward(x, Pass::evaluation()).download();

  Array4 a(2, 6, 70, 90);
  a.data = x_values;
  for (size_t i = 0; i < encoder.layer_count(); ++i) {
    auto& layer = encoder.layer(i);
    a = reference::conv2d_forward(a, layer.weight().value.download(), layer.bias().value.download(), layer.shape(),
                                  layer.leaky_relu(), kLeakyReluSlope);
  }
  ASSERT_EQ(first.size(), a.data.size());
  for (size_t i = 0; i < first.size(); ++i) EXPECT_NEAR(first[i], a.data[i], 1e-11 * (1 + std::abs(a.data[i]))) << i;

  // Determinism: forward and backward twice from the same state give the same bits.
  auto gradients = [&] {
    for (auto* p : encoder.parameters()) p->grad.fill(0.0);
    encoder.forward(x, Pass::evaluation());
    auto dy = Tensor<double>::from_host(context, encoder.output_shape(input),
                                        testing::random_values<double>(first.size(), 4));
    Tensor<double> dx(context, input);
    encoder.backward(dy, &dx);
    std::vector<std::vector<double>> all = {dx.download()};
    for (auto* p : encoder.parameters()) all.push_back(p->grad.download());
    return all;
  };
  EXPECT_EQ(encoder.forward(x, Pass::evaluation()).download(), first);
  EXPECT_EQ(gradients(), gradients());
}

TEST(FlowNetEncoder, FloatRunsAreBitwiseRepeatable) {
  Context& context = testing::device();
  EncoderConfig config;
  config.width_multiplier = 0.125;
  FlowNetEncoder<float> encoder(context, config);
  HostRandom random(9);
  encoder.init_default(random);
  const Shape input = {3, 6, 64, 96};
  auto x = Tensor<float>::from_host(context, input, testing::random_values<float>(element_count(input), 1));
  auto run = [&] {
    for (auto* p : encoder.parameters()) p->grad.fill(0.0f);
    std::vector<std::vector<float>> all = {encoder.forward(x, Pass::evaluation()).download()};
    auto dy = Tensor<float>::from_host(context, encoder.output_shape(input),
                                       testing::random_values<float>(all[0].size(), 2));
    encoder.backward(dy, nullptr);
    for (auto* p : encoder.parameters()) all.push_back(p->grad.download());
    return all;
  };
  EXPECT_EQ(run(), run());
}

// The encoder keeps each layer's column matrix from forward for backward (within a budget), and
// backward consumes it: a second backward after one forward rebuilds them, and both give the same
// bits (the rebuilt path is the one the convolution tests check against the host reference).
TEST(FlowNetEncoder, KeptColumnsGiveTheSameGradientsAsRebuiltOnes) {
  Context& context = testing::device();
  EncoderConfig config;
  config.width_multiplier = 0.125;
  FlowNetEncoder<float> encoder(context, config);
  HostRandom random(5);
  encoder.init_default(random);
  const Shape input = {3, 6, 64, 96};
  auto x = Tensor<float>::from_host(context, input, testing::random_values<float>(element_count(input), 6));
  const auto dy_values = testing::random_values<float>(element_count(encoder.output_shape(input)), 7);
  auto backward = [&] {
    for (auto* p : encoder.parameters()) p->grad.fill(0.0f);
    auto dy = Tensor<float>::from_host(context, encoder.output_shape(input), dy_values);
    Tensor<float> dx(context, input);
    encoder.backward(dy, &dx);
    std::vector<std::vector<float>> all = {dx.download()};
    for (auto* p : encoder.parameters()) all.push_back(p->grad.download());
    return all;
  };
  encoder.forward(x, Pass::evaluation());
  const auto kept = backward();
  const auto rebuilt = backward();
  EXPECT_EQ(kept, rebuilt);
}

}  // namespace
}  // namespace magicvo
