// Packed parameters (layers/parameter.hpp): one buffer for every value and one for every gradient,
// so that zeroing, the sums of squares and the optimizer are one launch each. Packing must change
// no number: the same sums and the same updates, bit for bit, as separately allocated parameters.
#include <gtest/gtest.h>

#include <memory>

#include "model/magicvo.hpp"
#include "optim/grad_clip.hpp"
#include "optim/optimizer.hpp"
#include "test_support.hpp"

namespace magicvo {
namespace {

// Sizes with several reduction groups each, tails that are not a multiple of 16, and a scalar.
const std::vector<Shape> kShapes = {{300, 1001}, {17}, {1}, {64, 3, 3, 3}, {70001}};

// Parameters with seeded values and gradients; packed or each in its own buffers.
std::vector<std::unique_ptr<Parameter<float>>> make_parameters(Context& context, bool packed, uint32_t seed) {
  std::vector<std::unique_ptr<Parameter<float>>> owned;
  ParameterList<float> list;
  for (size_t i = 0; i < kShapes.size(); ++i) {
    owned.push_back(std::make_unique<Parameter<float>>(context, "p" + std::to_string(i), kShapes[i]));
    owned.back()->value.upload(testing::random_values<float>(element_count(kShapes[i]), seed + uint32_t(i)));
    list.push_back(owned.back().get());
  }
  if (packed) pack_parameters(list);
  for (size_t i = 0; i < list.size(); ++i)
    list[i]->grad.upload(testing::random_values<float>(list[i]->grad.numel(), seed + 100 + uint32_t(i)));
  return owned;
}

ParameterList<float> list_of(const std::vector<std::unique_ptr<Parameter<float>>>& owned) {
  ParameterList<float> list;
  for (const auto& p : owned) list.push_back(p.get());
  return list;
}

TEST(ParameterPacking, PackingKeepsTheValuesZeroesTheGradientsAndMakesOneRun) {
  Context& context = testing::device();
  auto separate = make_parameters(context, false, 1);
  const ParameterList<float> list = list_of(separate);
  EXPECT_EQ(contiguous_runs(list).size(), kShapes.size());  // each in its own buffers
  std::vector<std::vector<float>> before;
  for (auto* p : list) before.push_back(p->value.download());
  pack_parameters(list);
  const auto runs = contiguous_runs(list);
  ASSERT_EQ(runs.size(), 1u);
  size_t total = 0;
  for (size_t i = 0; i < list.size(); ++i) {
    EXPECT_EQ(list[i]->value.shape(), kShapes[i]);
    EXPECT_EQ(list[i]->value.download(), before[i]) << list[i]->name;
    for (float g : list[i]->grad.download()) ASSERT_EQ(g, 0.0f) << list[i]->name;
    EXPECT_EQ(list[i]->value.offset(), total);
    total += list[i]->value.numel();
  }
  EXPECT_EQ(runs[0].begin, 0u);
  EXPECT_EQ(runs[0].end, list.size());
  EXPECT_EQ(runs[0].values.numel(), total);
  EXPECT_EQ(runs[0].gradients.numel(), total);
  // A list that skips one is two runs; the model's parameters are one.
  EXPECT_EQ(contiguous_runs(ParameterList<float>{list[0], list[2], list[3]}).size(), 2u);
  ModelConfig tiny;
  tiny.input_height = 64, tiny.input_width = 64, tiny.lstm_hidden = 8, tiny.lstm_layers = 1, tiny.head_hidden = 4;
  tiny.encoder.width_multiplier = 0.125;
  MagicVO<float> model(context, tiny);
  EXPECT_EQ(contiguous_runs(model.parameters()).size(), 1u);
}

TEST(ParameterPacking, OneLaunchGivesEachTensorTheBitsOfItsOwnBuffer) {
  Context& context = testing::device();
  auto separate = make_parameters(context, false, 7), packed = make_parameters(context, true, 7);
  std::vector<const Tensor<float>*> a, b;
  for (size_t i = 0; i < kShapes.size(); ++i) a.push_back(&separate[i]->grad), b.push_back(&packed[i]->grad);
  const SquareSums<float> one_launch = enqueue_sums_of_squares(b);
  ASSERT_EQ(one_launch.launches.size(), 1u);
  EXPECT_EQ(enqueue_sums_of_squares(a).launches.size(), kShapes.size());
  const std::vector<double> got = sums_of_squares(b), want = sums_of_squares(a);
  for (size_t i = 0; i < kShapes.size(); ++i) {
    EXPECT_EQ(got[i], want[i]) << "tensor " << i;  // bit for bit
    double host = 0;
    for (float g : packed[i]->grad.download()) host += double(g) * double(g);
    EXPECT_NEAR(got[i], host, 1e-5 * host) << "tensor " << i;
  }
  // Reused buffers (a training step's second call) give the same sums.
  const SquareSums<float> again = enqueue_sums_of_squares(b, &one_launch);
  EXPECT_EQ(again.partial.buffer()(), one_launch.partial.buffer()());
  EXPECT_EQ(again.partial.download(), one_launch.partial.download());
}

// Three steps of every optimizer under a clipping coefficient that applies to the middle
// parameters only (the packed run splits into three launches): the same values and state, bit
// for bit, as with each parameter in its own buffers.
TEST(ParameterPacking, EveryOptimizerUpdatesPackedParametersAsSeparateOnes) {
  Context& context = testing::device();
  const Tensor<float> control = Tensor<float>::from_host(context, {3}, {0.37f, 1.0f, 0.0f});
  for (const auto& [type, name] : kOptimizerTypeNames) {
    OptimizerConfig c;
    c.type = type;
    c.learning_rate = 0.01, c.weight_decay = 0.001, c.momentum = 0.9, c.initial_accumulator = 0.1;
    auto separate = make_parameters(context, false, 3), packed = make_parameters(context, true, 3);
    const ParameterList<float> a = list_of(separate), b = list_of(packed);
    auto on_separate = make_optimizer<float>(c, a), on_packed = make_optimizer<float>(c, b);
    for (int step = 0; step < 3; ++step) {
      on_separate->step(control, {a[1], a[2], a[3]});
      on_packed->step(control, {b[1], b[2], b[3]});
    }
    for (size_t i = 0; i < a.size(); ++i) EXPECT_EQ(b[i]->value.download(), a[i]->value.download()) << name << " " << i;
    const auto state_a = on_separate->state(), state_b = on_packed->state();
    ASSERT_EQ(state_a.size(), state_b.size());
    for (size_t i = 0; i < state_a.size(); ++i) {
      EXPECT_EQ(state_b[i].name, state_a[i].name);
      EXPECT_EQ(state_b[i].tensor->shape(), state_a[i].tensor->shape());
      EXPECT_EQ(state_b[i].tensor->download(), state_a[i].tensor->download()) << state_a[i].name;
    }
  }
}

}  // namespace
}  // namespace magicvo
