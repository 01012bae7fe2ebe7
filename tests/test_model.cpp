// The assembled model, its configuration, the loss and the optimizers.
#include <gtest/gtest.h>

#include <nlohmann/json.hpp>

#include <algorithm>
#include <cmath>
#include <set>
#include <filesystem>
#include <fstream>

#include "trainers/config.hpp"
#include "datasets/kitti.hpp"
#include "layers/conv2d.hpp"
#include "datasets/tum.hpp"
#include "metrics/kitti_metrics.hpp"
#include "core/error.hpp"
#include "trainers/evaluation.hpp"
#include "trainers/training_step.hpp"
#include "core/math.hpp"
#include "test_support.hpp"

namespace magicvo {
namespace {

using testing::error_of;

const std::string kConfigs = std::string(MAGICVO_SOURCE_DIR) + "/configs/";

TEST(Config, PaperConfigIsThePapersModel) {
  const Config config = load_config(kConfigs + "paper.yaml");
  EXPECT_EQ(config.model.input_height, 192u);
  EXPECT_EQ(config.model.input_width, 640u);
  EXPECT_EQ(config.model.lstm_hidden, 1000u);
  EXPECT_EQ(config.model.lstm_layers, 2u);
  EXPECT_EQ(config.optimizer.type, OptimizerType::kAdagrad);
  EXPECT_DOUBLE_EQ(config.optimizer.learning_rate, 0.001);
  EXPECT_DOUBLE_EQ(config.optimizer.adagrad_eps, 1e-10);
  EXPECT_EQ(config.clip.scope, ClipScope::kLstm);
  EXPECT_FALSE(config.model.encoder.conv6_1);
  EXPECT_TRUE(config.model.encoder.final_activation);
  // The paper's model: about 293 million parameters (DESIGN.md), counted without allocating it.
  const size_t features = 1024 * 3 * 10, h = 1000;
  size_t lstm = 0;
  for (size_t l = 0; l < 2; ++l) lstm += 2 * (4 * h * ((l == 0 ? features : 2 * h) + h) + 8 * h);
  EXPECT_NEAR(double(lstm + 14612544 + (2000 * 128 + 128) + (128 * 6 + 6)), 293e6, 2e6);
}

TEST(Config, EveryConfigInTheProjectLoads) {
  for (const auto& entry : std::filesystem::directory_iterator(kConfigs))
    if (entry.path().extension() == ".yaml") {
      EXPECT_NO_THROW(load_config(entry.path().string())) << entry.path();
    }
}

// What a checkpoint stores: every key written out; it reads back to the same values, for every
// configuration of the project and one with awkward text.
TEST(Config, WrittenOutItReadsBackToTheSameValues) {
  for (const auto& entry : std::filesystem::directory_iterator(kConfigs))
    if (entry.path().extension() == ".yaml") {
      const Config config = load_config(entry.path().string());
      EXPECT_EQ(config_values(parse_config(config_to_yaml(config), "written")), config_values(config)) << entry.path();
    }
  Config odd = load_config(kConfigs + "tiny.yaml");
  odd.data.root = "/data/kitti: \"odometry\" #2";
  odd.train.pretrained = "";
  odd.optimizer.learning_rate = 1.0 / 3;
  odd.seed = 18446744073709551557ull;
  EXPECT_EQ(config_values(parse_config(config_to_yaml(odd), "written")), config_values(odd)) << config_to_yaml(odd);
}

// The paper's split as a benchmark (scripts/kitti_trajectories.sh --train): the demo's model,
// loss and optimizer exactly, on KITTI's training and test sequences, with no checkpoint chosen
// by the test sequences.
// One entry of the key table (trainers/config.cpp) is all a key needs to be read, range-checked,
// printed, written as YAML and compared on resume: train.inference_batch, as one example, by hand.
TEST(Config, OneTableEntryReadsPrintsWritesAndComparesAKey) {
  const Config defaults = parse_config("data:\n  batch: 4\n", "a.yaml");
  EXPECT_EQ(defaults.train.inference_batch, 0u);
  EXPECT_EQ(inference_batch(defaults), 4u) << "0: data.batch";
  const Config set = parse_config("data:\n  batch: 4\ntrain:\n  inference_batch: 3\n", "b.yaml");
  EXPECT_EQ(set.train.inference_batch, 3u);
  EXPECT_EQ(inference_batch(set), 3u);
  EXPECT_NE(config_to_yaml(set).find("  inference_batch: 3\n"), std::string::npos) << config_to_yaml(set);
  const auto values = config_values(set);
  EXPECT_NE(std::find(values.begin(), values.end(), std::pair<std::string, std::string>{"train.inference_batch", "3"}),
            values.end());
  EXPECT_NE(testing::error_of([] { parse_config("train:\n  inference_batch: -1\n", "c.yaml"); })
                .find("c.yaml:2: train.inference_batch must be a whole number"),
            std::string::npos);
  // Resumable: how many windows a forward pass predicts is not which run it is; data.batch is.
  const auto keys = resumable_keys();
  EXPECT_NE(std::find(keys.begin(), keys.end(), "train.inference_batch"), keys.end());
  EXPECT_EQ(std::find(keys.begin(), keys.end(), "data.batch"), keys.end());
  const auto changes = config_changes(defaults, set);
  ASSERT_EQ(changes.size(), 1u);
  EXPECT_EQ(changes[0].key, "train.inference_batch");
  EXPECT_EQ(changes[0].before, "0");
  EXPECT_EQ(changes[0].after, "3");
  EXPECT_TRUE(changes[0].allowed);
  const auto batch_change = config_changes(defaults, parse_config("data:\n  batch: 5\n", "d.yaml"));
  ASSERT_EQ(batch_change.size(), 1u);
  EXPECT_FALSE(batch_change[0].allowed);
}

TEST(Config, KittiSplitsAreTheDemoOnEachProtocolsSequences) {
  const Config demo = load_config(kConfigs + "demo.yaml"), split = load_config(kConfigs + "kitti_split.yaml");
  const auto a = config_values(demo), b = config_values(split);
  ASSERT_EQ(a.size(), b.size());
  std::set<std::string> differ;
  for (size_t i = 0; i < a.size(); ++i) {
    ASSERT_EQ(a[i].first, b[i].first);
    if (a[i].second != b[i].second) differ.insert(a[i].first);
  }
  // train.epochs: the demo trains 8 since recipe v6; the split's figures in the README were measured at 4.
  EXPECT_EQ(differ, (std::set<std::string>{"data.root", "data.train", "data.validate", "data.test", "train.validate",
                                           "train.time_budget_minutes", "train.epochs"}));
  EXPECT_EQ(parse_sequence_list(split.data.train), (std::vector<std::string>{"00", "02", "04", "06", "08", "10"}));
  EXPECT_EQ(parse_sequence_list(split.data.test), (std::vector<std::string>{"03", "05", "07", "09"}));
  EXPECT_FALSE(split.train.validate);
  // DeepVO's split and the self-supervised one: the paper's split's run on other sequences.
  const std::pair<const char*, std::pair<const char*, const char*>> others[] = {
      {"kitti_deepvo_split.yaml", {"00,01,02,08,09", "03,04,05,06,07,10"}},
      {"kitti_selfsup_split.yaml", {"00-08", "09,10"}}};
  for (const auto& [file, sequences] : others) {
    const Config other = load_config(kConfigs + file);
    const auto c = config_values(other);
    ASSERT_EQ(c.size(), b.size()) << file;
    std::set<std::string> changed;
    for (size_t i = 0; i < b.size(); ++i)
      if (b[i].second != c[i].second) changed.insert(b[i].first);
    EXPECT_EQ(changed, (std::set<std::string>{"data.train", "data.validate", "data.test"})) << file;
    EXPECT_EQ(parse_sequence_list(other.data.train), parse_sequence_list(sequences.first)) << file;
    EXPECT_EQ(parse_sequence_list(other.data.test), parse_sequence_list(sequences.second)) << file;
  }
}

TEST(Config, MistakesAreNamed) {
  EXPECT_NE(error_of([&] { parse_config("model:\n  lstm_hiden: 3\n", "x.yaml"); })
                .find("x.yaml:2: unknown key 'model.lstm_hiden'"),
            std::string::npos);
  EXPECT_NE(error_of([&] { parse_config("modle:\n  seed: 3\n", "x.yaml"); }).find("x.yaml:2: unknown section 'modle'"),
            std::string::npos);
  EXPECT_NE(error_of([&] { parse_config("model:\n  lstm_hidden: many\n", "x.yaml"); })
                .find("x.yaml:2: model.lstm_hidden must be a whole number written in digits, got 'many'"),
            std::string::npos);
  EXPECT_NE(error_of([&] { parse_config("model:\n  lstm_hidden: 2.5\n", "x.yaml"); }).find("whole number"),
            std::string::npos);
  EXPECT_NE(error_of([&] { parse_config("model:\n  lstm_dropout: 1.5\n", "x.yaml"); }).find("outside"),
            std::string::npos);
  EXPECT_NE(error_of([&] { parse_config("optimizer:\n  type: rmsprop\n", "x.yaml"); })
                .find("x.yaml:2: optimizer.type = 'rmsprop' is not one of: adagrad, adam or sgd"),
            std::string::npos);
  // A syntax error names the line and column and says what is wrong.
  const std::string syntax = error_of([&] { parse_config("model:\n  seed: 1\n  bad: [1, 2\n", "x.yaml"); });
  EXPECT_NE(syntax.find("x.yaml:4:1:"), std::string::npos) << syntax;  // where the reader gave up: the end
  EXPECT_NE(syntax.find("not valid YAML: end of sequence flow not found"), std::string::npos) << syntax;
  // A trailing comment after a text value is not part of it.
  EXPECT_EQ(parse_config("clip:\n  scope: all   # every parameter\n", "x.yaml").clip.scope, ClipScope::kAll);
  EXPECT_NE(error_of([] { load_config("/nonexistent/config.yaml"); }).find("/nonexistent/config.yaml"),
            std::string::npos);
}

// Numbers are taken exactly as written: nothing wraps at 2^32, rounds, or turns 1e30 into a cast
// of undefined result; a key given twice is refused naming both lines.
TEST(Config, NumbersAreExactAndInRangeAndKeysUnique) {
  auto error = [](const std::string& text) { return error_of([&] { parse_config(text, "n.yaml"); }); };
  EXPECT_NE(error("data:\n  batch: 4294967298\n").find("n.yaml:2: data.batch = 4294967298 is outside [1, 1048576]"),
            std::string::npos)
      << error("data:\n  batch: 4294967298\n");
  EXPECT_NE(error("train:\n  epochs: 1e30\n").find("train.epochs must be a whole number written in digits, got '1e30'"),
            std::string::npos)
      << error("train:\n  epochs: 1e30\n");
  EXPECT_NE(error("model:\n  seed: 1e30\n").find("model.seed must be a whole number"), std::string::npos);
  EXPECT_NE(error("model:\n  seed: 18446744073709551616\n").find("outside"), std::string::npos);
  EXPECT_NE(error("train:\n  max_steps: -1\n").find("train.max_steps must be a whole number"), std::string::npos);
  EXPECT_NE(error("optimizer:\n  learning_rate: 1e999\n").find("must be a number"), std::string::npos);
  EXPECT_NE(error("model:\n  frame_channels: 1\n").find("model.frame_channels = 1 is outside [3, 3]"),
            std::string::npos);
  // Seeds use the whole 64-bit range, exactly (a double would round this one).
  EXPECT_EQ(parse_config("model:\n  seed: 18446744073709551557\n", "n.yaml").seed, 18446744073709551557ull);
  EXPECT_EQ(parse_config("model:\n  seed: 9007199254740993\n", "n.yaml").seed, 9007199254740993ull);
  const std::string twice = error("data:\n  batch: 2\n  steps: 3\n  batch: 4\n");
  EXPECT_NE(twice.find("n.yaml:4: 'data.batch' is given twice (first at line 2)"), std::string::npos) << twice;
  EXPECT_NE(error("data:\n  batch: 2\ndata:\n  steps: 3\n").find("'data' is given twice"), std::string::npos);
}

// Configs are plain YAML: lists are YAML lists (text lists and ranges still read), and files
// written for the earlier OpenCV reader, with its '%YAML:1.0' first line, read the same, as the
// configuration stored in older checkpoints must.
TEST(Config, ListsAndTheOldHeaderRead) {
  const Config list = parse_config("data:\n  train: [00, 02, 04]\n  validate: \"05-07\"\n", "l.yaml");
  EXPECT_EQ(parse_sequence_list(list.data.train), (std::vector<std::string>{"00", "02", "04"}));
  EXPECT_EQ(parse_sequence_list(list.data.validate), (std::vector<std::string>{"05", "06", "07"}));
  const Config old = parse_config("%YAML:1.0\n---\ndata:\n  train: \"00 02\"\n  batch: 3\n", "old.yaml");
  EXPECT_EQ(old.data.batch, 3u);
  EXPECT_EQ(parse_sequence_list(old.data.train), (std::vector<std::string>{"00", "02"}));
}

TEST(PoseLoss, MatchesEquationFiveByHand) {
  Context& context = testing::device();
  // Two pairs: differences (1, 0, 0 | 0, 0, 0.1) and (0, 2, 0 | 0.2, 0, 0), w = 100.
  auto pose = Tensor<float>::from_host(context, {1, 2, 6}, {1, 0, 0, 0, 0, 0.1f, 0, 2, 0, 0.2f, 0, 0});
  auto target = Tensor<float>::from_host(context, {1, 2, 6}, std::vector<float>(12, 0.0f));
  Tensor<float> dpose(context, {1, 2, 6});
  const double loss = pose_loss(pose, target, 100.0, dpose);
  // ((1 + 100 * 0.01) + (4 + 100 * 0.04)) / 2 = (2 + 8) / 2 = 5
  EXPECT_NEAR(loss, 5.0, 1e-5);
  const auto d = dpose.download();  // 2 * diff * weight / 2
  EXPECT_NEAR(d[0], 1.0, 1e-6);
  EXPECT_NEAR(d[5], 10.0, 1e-5);
  EXPECT_NEAR(d[7], 2.0, 1e-6);
  EXPECT_NEAR(d[9], 20.0, 1e-5);
  EXPECT_EQ(d[1], 0.0f);
}

// Every optimizer against its torch.optim formula on the host, over three steps, at a constant rate
// and under a cosine schedule (one warm-up step, then 0.1 -> 0.02 over steps 1..3: by hand, the
// rates are 0.1, 0.02 + 0.08 * (1 + cos(pi / 2)) / 2 = 0.06, and 0.02).
TEST(Optimizers, MatchTheirUpdateRules) {
  Context& context = testing::device();
  // 37 elements: two chunks of 16 that kernels/optim.cl updates as vectors, and 5 one by one.
  constexpr size_t n = 37;
  std::vector<double> p0(n), g(n);
  for (size_t i = 0; i < n; ++i) p0[i] = 0.5 * std::sin(1.0 + double(i)), g[i] = 0.3 * std::cos(2.0 * double(i)) + 0.05;
  for (const auto& [schedule_value, schedule] : kLearningRateScheduleNames)
  for (const auto& [type_value, type_name] : kOptimizerTypeNames) {
    const std::string type = type_name;
    OptimizerConfig c;
    c.type = type_value;
    c.learning_rate = 0.1;
    c.schedule = schedule_value;
    const bool cosine = schedule_value == LearningRateSchedule::kCosine;
    if (cosine) c.warmup_steps = 1, c.schedule_steps = 3, c.final_fraction = 0.2;
    const double rate[4] = {0, 0.1, cosine ? 0.06 : 0.1, cosine ? 0.02 : 0.1};
    c.weight_decay = 0.01;
    c.momentum = 0.9;
    c.lr_decay = 0.05;
    c.initial_accumulator = 0.1;
    MAGICVO_REQUIRE(context.has_fp64(), "no cl_khr_fp64");
    Parameter<double> p(context, "w", {n});
    p.value.upload(p0);
    p.grad.upload(g);
    auto optimizer = make_optimizer<double>(c, {&p});
    std::vector<double> want = p0, s1(n, type == "adagrad" ? 0.1 : 0.0), s2(n, 0.0);
    for (int step = 1; step <= 3; ++step) {
      optimizer->step();
      for (size_t i = 0; i < n; ++i) {
        const double grad = g[i] + c.weight_decay * want[i];
        if (type == "adagrad") {
          s1[i] += grad * grad;
          want[i] -= rate[step] / (1 + (step - 1) * c.lr_decay) * grad / (std::sqrt(s1[i]) + c.adagrad_eps);
        } else if (type == "adam") {
          s1[i] = c.beta1 * s1[i] + (1 - c.beta1) * grad;
          s2[i] = c.beta2 * s2[i] + (1 - c.beta2) * grad * grad;
          const double bc1 = 1 - std::pow(c.beta1, step), bc2 = 1 - std::pow(c.beta2, step);
          want[i] -= rate[step] / bc1 * s1[i] / (std::sqrt(s2[i]) / std::sqrt(bc2) + c.adam_eps);
        } else {
          s1[i] = step == 1 ? grad : c.momentum * s1[i] + grad;
          want[i] -= rate[step] * s1[i];
        }
      }
      const auto got = p.value.download();
      for (size_t i = 0; i < n; ++i)
        EXPECT_NEAR(got[i], want[i], 1e-14) << type << " " << schedule << " step " << step << " i " << i;
    }
    EXPECT_EQ(optimizer->steps(), 3u);
    const auto state = optimizer->state();
    ASSERT_FALSE(state.empty()) << type;
    EXPECT_EQ(state[0].name, type == "adagrad" ? "w/sum" : type == "adam" ? "w/exp_avg" : "w/momentum_buffer");
  }
}

// Every option's names (core/enum_names.hpp): each value has one name of its own, each name reads
// back as its value, and anything else is refused naming what was asked and the choices.
template <typename E>
void expect_names_round_trip() {
  std::set<std::string> seen;
  for (const auto& [value, name] : enum_names(E{})) {
    EXPECT_TRUE(seen.insert(name).second) << name << " names two values";
    EXPECT_EQ(enum_from_name<E>(name), value) << name;
    EXPECT_STREQ(name_of(value), name);
  }
  EXPECT_FALSE(enum_from_name<E>("Not-A-Name"));
  EXPECT_NE(error_of([] { parse_enum<E>("Not-A-Name", "the option"); })
                .find("the option is 'Not-A-Name': use " + enum_choices<E>()),
            std::string::npos);
}

TEST(Config, EveryOptionIsAnEnumWithOneNamePerValue) {
  expect_names_round_trip<OptimizerType>();
  expect_names_round_trip<LearningRateSchedule>();
  expect_names_round_trip<ClipScope>();
  expect_names_round_trip<EncoderInit>();
  expect_names_round_trip<GemmBackend>();
  expect_names_round_trip<Alignment>();
  expect_names_round_trip<ConvAlgorithm>();
  expect_names_round_trip<DataLayout>();
  expect_names_round_trip<PoseFormat>();
  EXPECT_EQ(enum_choices<OptimizerType>(), "adagrad, adam or sgd");
  EXPECT_EQ(enum_choices<ClipScope>(), "lstm or all");
  // The names a configuration is written with are the tables', and read back to the same values.
  Config config = parse_config("optimizer:\n  type: sgd\n  schedule: cosine\nclip:\n  scope: all\nmodel:\n"
                               "  encoder_init: pytorch\ngemm:\n  backend: host\n",
                               "e.yaml");
  const Config again = parse_config(config_to_yaml(config), "again.yaml");
  EXPECT_EQ(again.optimizer.type, OptimizerType::kSgd);
  EXPECT_EQ(again.optimizer.schedule, LearningRateSchedule::kCosine);
  EXPECT_EQ(again.clip.scope, ClipScope::kAll);
  EXPECT_EQ(again.model.encoder.init, EncoderInit::kPyTorch);
  EXPECT_EQ(again.gemm_backend, GemmBackend::kHost);
}

// The schedule by hand: warm-up 4 steps to 0.1, cosine to 0.01 at step 12, flat after.
TEST(Optimizers, WarmUpThenCosineSchedule) {
  OptimizerConfig c;
  c.learning_rate = 0.1;
  c.schedule = LearningRateSchedule::kCosine;
  c.warmup_steps = 4, c.schedule_steps = 12, c.final_fraction = 0.1;
  EXPECT_DOUBLE_EQ(scheduled_learning_rate(c, 1), 0.025);
  EXPECT_DOUBLE_EQ(scheduled_learning_rate(c, 4), 0.1);
  EXPECT_DOUBLE_EQ(scheduled_learning_rate(c, 5), 0.01 + 0.09 * 0.5 * (1 + std::cos(kPi / 8)));
  EXPECT_DOUBLE_EQ(scheduled_learning_rate(c, 8), 0.055);  // half way: the mean of 0.1 and 0.01
  EXPECT_DOUBLE_EQ(scheduled_learning_rate(c, 12), 0.01);
  EXPECT_DOUBLE_EQ(scheduled_learning_rate(c, 40), 0.01);
  c.schedule = LearningRateSchedule::kConstant;
  EXPECT_DOUBLE_EQ(scheduled_learning_rate(c, 2), 0.05);
  EXPECT_DOUBLE_EQ(scheduled_learning_rate(c, 40), 0.1);
  c.schedule = LearningRateSchedule::kCosine;
  c.schedule_steps = 4;
  EXPECT_NE(error_of([&] { make_optimizer<float>(c, {}); }).find("schedule_steps (4) beyond warmup_steps (4)"),
            std::string::npos);
}

// Adam's step m / (sqrt(v) + eps) and Adagrad's g / (sqrt(sum g^2) + eps) are 0 / 0 = NaN for a
// parameter whose gradients have all been 0, unless eps is a normal number of the step's
// arithmetic (or Adagrad's accumulator starts above 0): anything less is refused before the run,
// naming the key.
TEST(Optimizers, AnEpsThatLetsAZeroGradientGiveZeroOverZeroIsRefused) {
  OptimizerConfig adam;
  adam.type = OptimizerType::kAdam;
  adam.adam_eps = 0;
  EXPECT_NE(error_of([&] { make_optimizer<float>(adam, {}); }).find("optimizer.adam_eps = 0 would make Adam's step 0/0"),
            std::string::npos);
  adam.adam_eps = 1e-40;  // a float subnormal, which GPUs flush to 0; a normal double
  EXPECT_NE(error_of([&] { make_optimizer<float>(adam, {}); }).find("optimizer.adam_eps = 1e-40"), std::string::npos);
  EXPECT_NO_THROW(make_optimizer<double>(adam, {}));
  adam.adam_eps = 1e-8;
  EXPECT_NO_THROW(make_optimizer<float>(adam, {}));

  OptimizerConfig adagrad;
  adagrad.adagrad_eps = 0;
  EXPECT_NE(error_of([&] { make_optimizer<float>(adagrad, {}); })
                .find("optimizer.adagrad_eps = 0 with optimizer.initial_accumulator = 0"),
            std::string::npos);
  adagrad.initial_accumulator = 0.1;  // sqrt(0.1) + 0 is no zero
  EXPECT_NO_THROW(make_optimizer<float>(adagrad, {}));
}

TEST(MagicVOModel, ShapesNamesAndSeededInitialisation) {
  Context& context = testing::device();
  const Config config = load_config(kConfigs + "tiny.yaml");
  MagicVO<float> model(context, config.model);
  EXPECT_EQ(model.feature_size(), 64u * 1 * 2);
  const auto parameters = model.parameters();
  EXPECT_EQ(parameters.front()->name, "conv1.0.weight");
  EXPECT_EQ(parameters[18]->name, "lstm.weight_ih_l0");
  EXPECT_EQ(parameters.back()->name, "fc.2.bias");
  model.init_default(config.seed);
  MagicVO<float> same(context, config.model), other(context, config.model);
  same.init_default(config.seed);
  other.init_default(config.seed + 1);
  EXPECT_EQ(model.parameters()[0]->value.download(), same.parameters()[0]->value.download());
  EXPECT_NE(model.parameters()[0]->value.download(), other.parameters()[0]->value.download());
  // The encoder: FlowNetPytorch's kaiming normal, conv1's fan_in 6*7*7 gives sd sqrt(2 / (1.01 * 294)),
  // biases 0. The LSTM: PyTorch's U(-1/sqrt(H), 1/sqrt(H)) with H = 16.
  const auto conv1 = model.parameters()[0]->value.download();
  double squares = 0;
  for (float v : conv1) squares += double(v) * v;
  const double sd = std::sqrt(squares / conv1.size()), want = std::sqrt(2.0 / (1.01 * 294));
  EXPECT_NEAR(sd, want, 4 * want / std::sqrt(2.0 * conv1.size())) << "sample sd of " << conv1.size() << " normals";
  for (float v : model.parameters()[1]->value.download()) EXPECT_EQ(v, 0.0f);
  for (float v : model.lstm().parameters()[0]->value.download()) EXPECT_LT(std::abs(v), 0.25f);
  ModelConfig pytorch_init = config.model;
  pytorch_init.encoder.init = EncoderInit::kPyTorch;
  MagicVO<float> default_init(context, pytorch_init);
  default_init.init_default(config.seed);
  for (float v : default_init.parameters()[0]->value.download()) EXPECT_LT(std::abs(v), 1 / std::sqrt(294.0f));

  auto frames = Tensor<float>::from_host(context, {2, 4, 3, 64, 128}, testing::random_values<float>(2 * 4 * 3 * 64 * 128, 1));
  EXPECT_EQ(model.forward(frames, Pass::evaluation()).shape(), (Shape{2, 3, 6}));
  Tensor<float> wrong(context, {2, 4, 3, 64, 120});
  EXPECT_NE(error_of([&] { model.forward(wrong, Pass::evaluation()); }).find("(B, T+1 >= 2, 3, 64, 128)"), std::string::npos);
}

// The standardised head is the plain head followed by pose = mean + std * raw, per component: its
// forward against the plain head's output mapped on the host, its input gradient against the plain
// head's given the chain rule's dpose * std. Bad statistics are refused by component.
TEST(PoseHead, StandardisedOutputIsMeanPlusStdTimesThePlainHead) {
  Context& context = testing::device();
  MAGICVO_REQUIRE(context.has_fp64(), "no cl_khr_fp64 on " << context.info().name);
  const PoseHead<double>::PoseArray mean{0.01, -0.002, 0.9, 0.0003, -0.001, 0.0},
      deviation{0.012, 0.003, 0.3, 0.0012, 0.015, 0.002};
  PoseHead<double> plain(context, "fc", 10, 8), standardized(context, "fc", 10, 8);
  HostRandom random_a(3), random_b(3);
  plain.init_default(random_a);
  standardized.init_default(random_b);
  standardized.set_output_standardization(mean, deviation);
  const size_t rows = 7;
  auto x = Tensor<double>::from_host(context, {rows, 10}, testing::random_values<double>(rows * 10, 5));
  const auto raw = plain.forward(x, Pass::evaluation()).download(), pose = standardized.forward(x, Pass::evaluation()).download();
  for (size_t i = 0; i < rows * 6; ++i) EXPECT_NEAR(pose[i], mean[i % 6] + deviation[i % 6] * raw[i], 1e-15) << i;

  const auto upstream = testing::random_values<double>(rows * 6, 6);
  std::vector<double> chained(upstream);
  for (size_t i = 0; i < chained.size(); ++i) chained[i] *= deviation[i % 6];
  auto dpose_plain = Tensor<double>::from_host(context, {rows, 6}, chained);
  auto dpose_standardized = Tensor<double>::from_host(context, {rows, 6}, upstream);
  Tensor<double> dx_plain(context, {rows, 10}), dx_standardized(context, {rows, 10});
  for (auto* p : plain.parameters()) p->grad.fill(0);
  for (auto* p : standardized.parameters()) p->grad.fill(0);
  plain.backward(dpose_plain, &dx_plain);
  standardized.backward(dpose_standardized, &dx_standardized);
  const auto a = dx_plain.download(), b = dx_standardized.download();
  for (size_t i = 0; i < a.size(); ++i) EXPECT_NEAR(a[i], b[i], 1e-15) << i;
  const auto wa = plain.parameters()[2]->grad.download(), wb = standardized.parameters()[2]->grad.download();
  for (size_t i = 0; i < wa.size(); ++i) EXPECT_NEAR(wa[i], wb[i], 1e-15) << i;

  auto bad = deviation;
  bad[4] = 0;
  EXPECT_NE(error_of([&] { standardized.set_output_standardization(mean, bad); }).find("component 4"), std::string::npos);
}

// The memory plan (planned_step_elements, from MagicVO::planned_elements) is what a first training
// step allocates, to the byte: the context's own count of the buffers made, less the two things
// the plan leaves out (the gradients' partial sums and CLBlast's GEMM scratch, whose growth the
// context reports). The layouts: MagicVO in float and in double, DeepVO's (batch norms, one
// direction, one linear layer), and a frozen encoder (run as in evaluation: no gradients there).
template <typename T>
void expect_a_step_allocates_its_plan(const std::string& what, Config config, bool frozen) {
  SCOPED_TRACE(what);
  Context& context = testing::device();
  MagicVO<T> model(context, config.model);
  model.init_default(config.seed);
  ParameterList<T> trained = model.parameters();
  if (frozen) {
    model.set_encoder_frozen(true);
    trained = model.lstm().parameters();
    for (auto* p : model.head().parameters()) trained.push_back(p);
  }
  config.optimizer.schedule_steps = 10;  // the trainer sets it from the epochs
  auto optimizer = make_optimizer<T>(config.optimizer, trained);
  const size_t batch = 3, steps = 4;
  const size_t planned = planned_step_elements(model, batch, steps) * sizeof(T);
  context.finish();
  const uint64_t before = context.allocated_bytes(), scratch_before = context.scratch_bytes();
  const Shape frames_shape = {batch, steps + 1, 3, config.model.input_height, config.model.input_width};
  std::vector<T> values(element_count(frames_shape));
  for (size_t i = 0; i < values.size(); ++i) values[i] = T(std::sin(0.37 * double(i)));
  auto frames = Tensor<T>::from_host(context, frames_shape, values);
  auto target = Tensor<T>::from_host(context, {batch, steps, 6}, std::vector<T>(batch * steps * 6, T(0.1)));
  RandomStream stream{config.seed, 0};
  StepBuffers<T> buffers;
  const StepResult result = training_step(model, buffers, *optimizer, frames, target, stream, config.loss, config.clip);
  context.finish();
  ASSERT_TRUE(std::isfinite(result.loss));
  const uint64_t made = context.allocated_bytes() - before;
  const uint64_t left_out = buffers.square_sums.partial.numel() * sizeof(T) + (context.scratch_bytes() - scratch_before);
  std::printf("%s: planned %zu bytes; the step made %llu, of which partial sums and GEMM scratch %llu\n", what.c_str(),
              planned, static_cast<unsigned long long>(made), static_cast<unsigned long long>(left_out));
  EXPECT_EQ(made - left_out, planned);
}

// And an evaluation pass (predict, eval, validation), on a model that has not run.
template <typename T>
void expect_an_evaluation_pass_allocates_its_plan(const std::string& what, const Config& config) {
  SCOPED_TRACE(what);
  Context& context = testing::device();
  MagicVO<T> model(context, config.model);
  model.init_default(config.seed);
  const size_t batch = 2, steps = 5;
  const size_t planned = planned_prediction_elements(model, batch, steps) * sizeof(T);
  context.finish();
  const uint64_t before = context.allocated_bytes(), scratch_before = context.scratch_bytes();
  const Shape frames_shape = {batch, steps + 1, 3, config.model.input_height, config.model.input_width};
  auto frames = Tensor<T>::from_host(context, frames_shape, std::vector<T>(element_count(frames_shape), T(0.25)));
  model.forward(frames, Pass::evaluation());
  context.finish();
  const uint64_t made = context.allocated_bytes() - before, scratch = context.scratch_bytes() - scratch_before;
  std::printf("%s, an evaluation pass: planned %zu bytes; it made %llu, of which GEMM scratch %llu\n", what.c_str(),
              planned, static_cast<unsigned long long>(made), static_cast<unsigned long long>(scratch));
  EXPECT_EQ(made - scratch, planned);
}

TEST(MemoryPlan, AFirstTrainingStepAndAnEvaluationPassAllocateWhatTheirPlansSay) {
  const Config tiny = load_config(kConfigs + "tiny.yaml");
  expect_a_step_allocates_its_plan<float>("MagicVO, float", tiny, false);
  if (testing::device().has_fp64()) expect_a_step_allocates_its_plan<double>("MagicVO, double", tiny, false);
  else if (testing::full_run_required()) ADD_FAILURE() << "no fp64 on the device";
  Config deepvo = tiny;
  deepvo.model.encoder.batch_norm = true;
  deepvo.model.lstm_bidirectional = false;
  deepvo.model.head_hidden = 0;
  ASSERT_EQ(architecture_name(deepvo.model), "DeepVO");
  expect_a_step_allocates_its_plan<float>("DeepVO, float", deepvo, false);
  expect_a_step_allocates_its_plan<float>("MagicVO, frozen encoder", tiny, true);
  expect_an_evaluation_pass_allocates_its_plan<float>("MagicVO", tiny);
  expect_an_evaluation_pass_allocates_its_plan<float>("DeepVO", deepvo);
}

// Overfitting one fixed batch: 100 Adagrad steps take the loss below what the best constant
// prediction (each component's mean) gives, so the model fits each pair, not just the average.
// Dropout is off so that the loss measures the fit, not the masks.
TEST(MagicVOModel, LossFallsBelowTheConstantPredictionOnAFixedBatch) {
  Context& context = testing::device();
  constexpr int kSteps = 100;
  Config config = load_config(kConfigs + "tiny.yaml");
  config.model.lstm_dropout = config.model.head_dropout = 0.0;
  config.optimizer.schedule_steps = kSteps;  // the trainer sets it from the epochs; here, the steps below
  MagicVO<float> model(context, config.model);
  model.init_default(config.seed);
  auto optimizer = make_optimizer<float>(config.optimizer, model.parameters());
  const Shape frames_shape = {2, 4, 3, 64, 128};
  auto frames = Tensor<float>::from_host(context, frames_shape, testing::random_values<float>(element_count(frames_shape), 3));
  const auto target_values = testing::random_values<float>(36, 4, -0.2f, 0.2f);
  auto target = Tensor<float>::from_host(context, {2, 3, 6}, target_values);
  double constant_prediction = 0;  // equation 5 for the per-component mean of the 6 pairs
  for (size_t c = 0; c < 6; ++c) {
    double mean = 0;
    for (size_t p = 0; p < 6; ++p) mean += target_values[p * 6 + c] / 6.0;
    for (size_t p = 0; p < 6; ++p)
      constant_prediction += (c < 3 ? 1.0 : config.loss.rotation_weight) * std::pow(target_values[p * 6 + c] - mean, 2) / 6.0;
  }
  RandomStream stream{config.seed, 0};
  StepBuffers<float> buffers;
  std::vector<double> losses;
  for (int step = 0; step < kSteps; ++step)
    losses.push_back(training_step(model, buffers, *optimizer, frames, target, stream, config.loss, config.clip).loss);
  std::printf("loss: first %.4f, step 10 %.4f, step 50 %.4f, last %.4f; the constant prediction's %.4f\n", losses[0],
              losses[10], losses[50], losses.back(), constant_prediction);
  for (size_t i = 0; i < losses.size(); i += 5) std::printf("%.3f ", losses[i]);
  std::printf("\n");
  for (double loss : losses) ASSERT_TRUE(std::isfinite(loss));
  // From about step 10 the curve depends on float rounding: a plateau near the constant
  // prediction (4.73) lasts longer or shorter. Measured at step 100: 3.54 with the host GEMM on
  // two threads, 0.45 on one, 0.29 with CLBlast, each bitwise repeatable; so the bar is the
  // constant prediction, not one backend's curve.
  EXPECT_LT(losses.back(), 0.9 * constant_prediction);
  double early = 0, late = 0;  // still falling at the end, not just after the first steps
  for (int i = 10; i < 20; ++i) early += losses[i];
  for (int i = kSteps - 10; i < kSteps; ++i) late += losses[i];
  EXPECT_LT(late, early);
}

// With clip.scope: lstm (the paper's), clipping measures only the LSTM's gradients; the step still
// looks at every one. Here the head's hidden layer is pushed to 3e38 (its bias) and its output
// weights to 1e-38, so the poses and the loss are finite while fc.2.weight's gradient
// (dpose * hidden) overflows to infinity. The step names that tensor and applies no update.
TEST(MagicVOModel, ANonFiniteGradientOutsideTheClippedSetStopsTheStepBeforeTheUpdate) {
  Context& context = testing::device();
  Config config = load_config(kConfigs + "tiny.yaml");
  config.clip.scope = ClipScope::kLstm;
  config.optimizer.schedule_steps = 10;
  config.model.lstm_dropout = config.model.head_dropout = 0.0;
  MagicVO<float> model(context, config.model);
  model.init_default(config.seed);
  auto optimizer = make_optimizer<float>(config.optimizer, model.parameters());
  Parameter<float>* hidden_bias = nullptr;
  Parameter<float>* output_weight = nullptr;
  for (auto* p : model.parameters()) {
    if (p->name == "fc.0.bias") hidden_bias = p;
    if (p->name == "fc.2.weight") output_weight = p;
  }
  ASSERT_TRUE(hidden_bias && output_weight);
  hidden_bias->value.upload(std::vector<float>(hidden_bias->value.numel(), 3e38f));
  output_weight->value.upload(std::vector<float>(output_weight->value.numel(), 1e-38f));
  const Shape frames_shape = {2, 4, 3, 64, 128};
  auto frames = Tensor<float>::from_host(context, frames_shape, testing::random_values<float>(element_count(frames_shape), 3));
  auto target = Tensor<float>::from_host(context, {2, 3, 6}, std::vector<float>(36, 0.0f));
  std::vector<std::vector<float>> before;
  for (auto* p : model.parameters()) before.push_back(p->value.download());
  std::vector<std::vector<float>> state_before;
  for (const auto& state : optimizer->state()) state_before.push_back(state.tensor->download());
  RandomStream stream{config.seed, 0};
  StepBuffers<float> buffers;
  const StepResult step = training_step(model, buffers, *optimizer, frames, target, stream, config.loss, config.clip);
  EXPECT_TRUE(std::isfinite(step.loss)) << step.loss;
  EXPECT_EQ(step.non_finite, "fc.2.weight (gradient)");
  // The device's step control skipped the update: parameters, optimizer state and step count as before.
  auto unchanged = [&](const char* when) {
    const auto parameters = model.parameters();
    for (size_t i = 0; i < parameters.size(); ++i)
      EXPECT_EQ(parameters[i]->value.download(), before[i]) << parameters[i]->name << " changed " << when;
    const auto state = optimizer->state();
    for (size_t i = 0; i < state.size(); ++i)
      EXPECT_EQ(state[i].tensor->download(), state_before[i]) << state[i].name << " changed " << when;
    EXPECT_EQ(optimizer->steps(), 0u) << when;
  };
  unchanged("after a non-finite gradient");
  // A non-finite loss: named, and nothing is updated either.
  auto nan_target = Tensor<float>::from_host(context, {2, 3, 6}, std::vector<float>(36, NAN));
  EXPECT_EQ(training_step(model, buffers, *optimizer, frames, nan_target, stream, config.loss, config.clip).non_finite, "loss");
  unchanged("after a non-finite loss");
}

// The per-stage profile only waits for the device at each stage's ends: a profiled step computes
// the same bits as an unprofiled one, and it records every stage of the step once.
TEST(StepProfile, AProfiledStepComputesTheSameBitsAndNamesEveryStage) {
  Context& context = testing::device();
  Config config = load_config(kConfigs + "tiny.yaml");
  config.optimizer.schedule_steps = 10;
  const Shape frames_shape = {2, 4, 3, 64, 128};
  auto frames = Tensor<float>::from_host(context, frames_shape, testing::random_values<float>(element_count(frames_shape), 3));
  auto target = Tensor<float>::from_host(context, {2, 3, 6}, testing::random_values<float>(36, 4, -0.2f, 0.2f));
  std::vector<std::vector<float>> weights;
  std::vector<double> losses;
  for (bool profiled : {false, true}) {
    MagicVO<float> model(context, config.model);
    model.init_default(config.seed);
    auto optimizer = make_optimizer<float>(config.optimizer, model.parameters());
    RandomStream stream{config.seed, 0};
    StepBuffers<float> buffers;
    context.profile().clear();
    context.profile().set_enabled(profiled);
    for (int step = 0; step < 2; ++step)
      losses.push_back(training_step(model, buffers, *optimizer, frames, target, stream, config.loss, config.clip).loss);
    context.profile().set_enabled(false);
    weights.push_back(model.lstm().parameters().front()->value.download());
    if (!profiled) {
      EXPECT_TRUE(context.profile().stages().empty());
      continue;
    }
    std::vector<std::string> names;
    for (const auto& stage : context.profile().stages()) {
      names.push_back(stage.name);
      EXPECT_EQ(stage.calls, 2u) << stage.name;
      EXPECT_GT(stage.seconds, 0.0) << stage.name;
    }
    EXPECT_EQ(names, (std::vector<std::string>{"zero gradients", "encoder forward", "lstm forward", "head forward",
                                                "loss", "head backward", "lstm backward", "encoder backward",
                                                "gradient norms", "optimizer", "read back"}));
  }
  EXPECT_EQ(losses[0], losses[2]);
  EXPECT_EQ(losses[1], losses[3]);
  EXPECT_EQ(weights[0], weights[1]);
}

// `bench step --json`: one object whose stages add up to no more than the profiled step, each
// layer stage with its FLOP rate (the encoder's beside its GEMMs' alone) and each streaming pass
// with its bandwidth.
TEST(StepProfile, BenchStepJsonReportsEveryStageConsistently) {
  std::string output;
  ASSERT_EQ(testing::run_command(fmt::format("{} bench step --config {}tiny.yaml --batch 2 --steps 3 --repeats 1 "
                                             "--no-torch --json", MAGICVO_CLI_PATH, kConfigs),
                                 output),
            0)
      << output;
  const auto json = nlohmann::json::parse(output.substr(output.find('{')));
  EXPECT_NEAR(json["seconds_per_pair"].get<double>(), json["step_seconds"].get<double>() / 6, 1e-12);
  EXPECT_GT(json["peak_rss_mib"].get<double>(), 10.0);
  EXPECT_FALSE(json["pytorch"]["measured"].get<bool>());
  double staged = 0, shares = 0;
  std::set<std::string> names;
  for (const auto& stage : json["stages"]) {
    names.insert(stage["stage"].get<std::string>());
    staged += stage["seconds"].get<double>();
    shares += stage["share"].get<double>();
  }
  EXPECT_LE(staged, json["profiled_step_seconds"].get<double>());
  EXPECT_LE(shares, 1.0 + 1e-9);
  EXPECT_NEAR(json["host_outside_stages_seconds"].get<double>(), json["profiled_step_seconds"].get<double>() - staged,
              1e-9);
  for (const auto& stage : json["stages"]) {
    const std::string name = stage["stage"];
    const bool layer = name.find("forward") != std::string::npos || name.find("backward") != std::string::npos;
    EXPECT_EQ(stage.contains("gflops"), layer) << name;
    if (layer) EXPECT_GT(stage["gflops"].get<double>(), 0.0) << name;
  }
  for (const char* name : {"encoder forward", "encoder backward", "lstm forward", "lstm backward", "optimizer"})
    EXPECT_TRUE(names.count(name)) << name;
  // The encoder's stages beside the rate of their GEMMs alone, measured in the run: the share is
  // the one rate over the other.
  for (const auto& stage : json["stages"]) {
    const std::string name = stage["stage"];
    EXPECT_EQ(stage.contains("gemm_alone_gflops"), name.rfind("encoder ", 0) == 0) << name;
    if (!stage.contains("gemm_alone_gflops")) continue;
    EXPECT_GT(stage["gemm_alone_gflops"].get<double>(), 0.0) << name;
    EXPECT_NEAR(stage["of_gemm_alone"].get<double>(),
                stage["gflops"].get<double>() / stage["gemm_alone_gflops"].get<double>(), 1e-12) << name;
  }
  EXPECT_GT(json["stages"][json["stages"].size() - 2]["gbytes_per_second"].get<double>(), 0.0);  // the optimizer
}

// `bench step --rounds 3`: ours and PyTorch's in turn three times; each side's figure is its best
// round, the ratio is the one over the other, and every round's ratio is its own pair's.
TEST(StepProfile, BenchStepRoundsTakeEachSidesBest) {
  std::string output;
  ASSERT_EQ(testing::run_command(fmt::format("{} bench step --config {}tiny.yaml --batch 1 --steps 2 --repeats 1 "
                                             "--rounds 3 --json", MAGICVO_CLI_PATH, kConfigs),
                                 output),
            0)
      << output;
  const auto json = nlohmann::json::parse(output.substr(output.find('{')));
  MAGICVO_REQUIRE(json["pytorch"]["measured"].get<bool>() ||
                      json["pytorch"]["why"].get<std::string>().find("not installed") == std::string::npos,
                  "python3-torch is not installed (apt-get install python3-torch)");
  ASSERT_TRUE(json["pytorch"]["measured"].get<bool>()) << json["pytorch"].dump();
  ASSERT_EQ(json["rounds"].size(), 3u);
  double ours = 1e300, theirs = 1e300;
  for (const auto& round : json["rounds"]) {
    ours = std::min(ours, round["magicvo_cl_seconds"].get<double>());
    theirs = std::min(theirs, round["pytorch_seconds"].get<double>());
    EXPECT_NEAR(round["ratio"].get<double>(),
                round["magicvo_cl_seconds"].get<double>() / round["pytorch_seconds"].get<double>(), 1e-12);
  }
  EXPECT_EQ(json["step_seconds"].get<double>(), ours);
  EXPECT_EQ(json["pytorch"]["step_seconds"].get<double>(), theirs);
  EXPECT_NEAR(json["ratio"].get<double>(), ours / theirs, 1e-12);
}

// `bench predict --json`: each rate is the pairs over its own time, the window and batch are the
// ones asked for, and the ratio is ours over PyTorch's rate for the same batch, window and model.
TEST(StepProfile, BenchPredictJsonReportsRatesConsistently) {
  std::string output;
  ASSERT_EQ(testing::run_command(fmt::format("{} bench predict --config {}tiny.yaml --window 3 --batch 2 --pairs 7 "
                                             "--repeats 1 --json", MAGICVO_CLI_PATH, kConfigs),
                                 output),
            0)
      << output;
  const auto json = nlohmann::json::parse(output.substr(output.find('{')));
  EXPECT_EQ(json["window"].get<size_t>(), 3u);
  EXPECT_EQ(json["batch"].get<size_t>(), 2u);
  EXPECT_EQ(json["pairs"].get<size_t>(), 7u);
  EXPECT_NEAR(json["forward_pairs_per_second"].get<double>() * json["forward_seconds"].get<double>(), 6.0, 1e-9);
  EXPECT_NEAR(json["predict_pairs_per_second"].get<double>() * json["predict_seconds"].get<double>(), 7.0, 1e-9);
  MAGICVO_REQUIRE(json["pytorch"]["measured"].get<bool>() ||
                      json["pytorch"]["why"].get<std::string>().find("not installed") == std::string::npos,
                  "python3-torch is not installed (apt-get install python3-torch)");
  ASSERT_TRUE(json["pytorch"]["measured"].get<bool>()) << json["pytorch"].dump();
  const double theirs = json["pytorch"]["forward_pairs_per_second"].get<double>();
  EXPECT_NEAR(theirs * json["pytorch"]["forward_seconds"].get<double>(), 6.0, 1e-9);
  EXPECT_NEAR(json["ratio"].get<double>(), json["forward_pairs_per_second"].get<double>() / theirs, 1e-12);
  EXPECT_NE(json["pytorch"]["output"].get<std::string>().find("eval B=2 T=3"), std::string::npos);
}

// After its first step, a training step allocates no device buffer: the model, its layers and the
// step keep theirs (counted by the context, every tensor's allocation included).
TEST(MagicVOModel, AStepAfterTheFirstAllocatesNothing) {
  Context& context = testing::device();
  Config config = load_config(kConfigs + "tiny.yaml");
  config.optimizer.schedule_steps = 10;
  MagicVO<float> model(context, config.model);
  model.init_default(config.seed);
  auto optimizer = make_optimizer<float>(config.optimizer, model.parameters());
  const Shape frames_shape = {2, 4, 3, 64, 128};
  auto frames = Tensor<float>::from_host(context, frames_shape, testing::random_values<float>(element_count(frames_shape), 3));
  auto target = Tensor<float>::from_host(context, {2, 3, 6}, testing::random_values<float>(36, 4, -0.2f, 0.2f));
  RandomStream stream{config.seed, 0};
  StepBuffers<float> buffers;
  training_step(model, buffers, *optimizer, frames, target, stream, config.loss, config.clip);
  const uint64_t after_first = context.allocation_count();
  for (int step = 0; step < 3; ++step) training_step(model, buffers, *optimizer, frames, target, stream, config.loss, config.clip);
  EXPECT_EQ(context.allocation_count(), after_first);
}

}  // namespace
}  // namespace magicvo
