// A device smaller than this one, emulated by opening the same device with smaller properties
// (the DeviceEntry a Context is made from): its largest buffer (CL_DEVICE_MAX_MEM_ALLOC_SIZE) and
// fp64. The work-group limits are emulated for real elsewhere: PoCL's POCL_MAX_WORK_GROUP_SIZE in
// scripts/test.sh's second pass, Oclgrind's --max-wgsize and --local-mem-size in scripts/oclgrind.sh.
#include <gtest/gtest.h>

#include <cmath>

#include "gradcheck/checks.hpp"
#include "optim/grad_clip.hpp"
#include "core/error.hpp"
#include "trainers/config.hpp"
#include "trainers/training_step.hpp"
#include "test_support.hpp"

namespace magicvo {
namespace {

const std::string kTinyConfig = std::string(MAGICVO_SOURCE_DIR) + "/configs/tiny.yaml";

// The parameters after one clipped Adam step from given gradients, and the gradients' norm: the
// passes over the parameters (their sums of squares, the clipping, the update), nothing else.
std::pair<double, std::vector<std::vector<float>>> clipped_update(Context& context, const Config& config) {
  MagicVO<float> model(context, config.model);
  model.init_default(config.seed);
  auto optimizer = make_optimizer<float>(config.optimizer, model.parameters());
  uint32_t seed = 1;
  for (auto* p : model.parameters()) p->grad.upload(testing::random_values<float>(p->grad.numel(), seed++));
  const double norm = clip_grad_norm(model.parameters(), 0.5);
  optimizer->step();
  std::vector<std::vector<float>> values;
  for (auto* p : model.parameters()) values.push_back(p->value.download());
  return {norm, values};
}

TEST(DeviceLimits, ParametersOverTheLargestBufferArePackedIntoSeveralAndUpdateTheSame) {
  Config config = load_config(kTinyConfig);
  config.optimizer.type = OptimizerType::kAdam;
  config.optimizer.schedule_steps = 10;
  // A Bi-LSTM of 128 per direction: its largest tensor (256 -> 4 x 128, the second layer's input
  // weights) is 512 KiB, the largest activation (the stacked frame pairs, (6, 6, 64, 128)) 1.1 MiB.
  config.model.lstm_hidden = 128;
  DeviceEntry small = testing::device().info();
  small.max_allocation_bytes = 1200 << 10;
  Context context(small);
  {
    MagicVO<float> model(context, config.model);
    const auto runs = contiguous_runs(model.parameters());
    EXPECT_GE(runs.size(), 2u);
    for (const auto& run : runs) EXPECT_LE(run.values.numel() * sizeof(float), small.max_allocation_bytes);
    EXPECT_EQ(contiguous_runs(MagicVO<float>(testing::device(), config.model).parameters()).size(), 1u);
  }
  // Each pass over the parameters is elementwise or sums each tensor on its own, so the buffers'
  // split changes no bit.
  EXPECT_EQ(clipped_update(context, config), clipped_update(testing::device(), config));
  // And a whole step runs there: the convolutions take fewer images per product (their workspace is
  // held to the largest buffer too), so its sums, and bits, are not the same.
  MagicVO<float> model(context, config.model);
  model.init_default(config.seed);
  auto optimizer = make_optimizer<float>(config.optimizer, model.parameters());
  const Shape frames_shape = {2, 4, 3, 64, 128};
  const auto frames =
      Tensor<float>::from_host(context, frames_shape, testing::random_values<float>(element_count(frames_shape), 3));
  const auto target = Tensor<float>::from_host(context, {2, 3, 6}, testing::random_values<float>(36, 4, -0.2f, 0.2f));
  RandomStream stream{config.seed, 0};
  StepBuffers<float> buffers;
  const StepResult step = training_step(model, buffers, *optimizer, frames, target, stream, config.loss, config.clip);
  EXPECT_TRUE(step.non_finite.empty()) << step.non_finite;
  EXPECT_TRUE(std::isfinite(step.loss) && step.loss > 0) << step.loss;
}

TEST(DeviceLimits, AParameterOverTheLargestBufferIsRefusedByNameBeforeAnythingIsAllocated) {
  Config config = load_config(kTinyConfig);
  DeviceEntry small = testing::device().info();
  small.max_allocation_bytes = 10000;  // conv3's weight, (16, 8, 5, 5), is the first over: 12,800 bytes
  Context context(small);
  try {
    MagicVO<float> model(context, config.model);
    FAIL() << "a model with a parameter over the device's largest buffer was built";
  } catch (const Error& error) {
    const std::string message = error.what();
    EXPECT_NE(message.find("parameter conv3.0.weight (16, 8, 5, 5) needs 12800 bytes"), std::string::npos) << message;
    EXPECT_NE(message.find("(10000 bytes, 0.0 MiB: CL_DEVICE_MAX_MEM_ALLOC_SIZE)"), std::string::npos) << message;
  }
}

TEST(DeviceLimits, WithoutFp64TheDoubleChecksSayTheyAreSkippedAndTheFloatChecksRun) {
  DeviceEntry no_fp64 = testing::device().info();
  no_fp64.fp64 = false;
  Context context(no_fp64);
  const GradCheckReport report = run_gradient_checks(context, "head");
  EXPECT_FALSE(report.use_double);
  EXPECT_TRUE(report.passed()) << format_gradient_report(report);
  EXPECT_GT(report.rows.size(), 0u);
  const std::string text = format_gradient_report(report);
  EXPECT_NE(text.find("double checks: skipped: the device lacks cl_khr_fp64"), std::string::npos) << text;
  EXPECT_NE(text.find("precision: float"), std::string::npos) << text;
  // With fp64 the same call runs in double and says nothing of it.
  const GradCheckReport with_fp64 = run_gradient_checks(testing::device(), "head");
  EXPECT_EQ(format_gradient_report(with_fp64).find("skipped: the device lacks"), std::string::npos);
  // A double tensor, and so a double training run, is refused there by name.
  try {
    Tensor<double> tensor(context, {4});
    FAIL() << "a double tensor was made on a device without fp64";
  } catch (const Error& error) {
    EXPECT_NE(std::string(error.what()).find("lacks cl_khr_fp64"), std::string::npos) << error.what();
  }
}

TEST(DeviceLimits, WorkGroupsOverAKernelsLimitAreRefusedByNameAndTheReductionsShrinkToFit) {
  DeviceEntry small = testing::device().info();
  small.max_work_group_size = 4;
  Context context(small);
  cl::Kernel& kernel = context.kernel("elementwise", "scale", precision_options<float>());
  try {
    context.check_group_fits(kernel, 8);
    FAIL() << "work-groups of 8 accepted where 4 is the limit";
  } catch (const Error& error) {
    EXPECT_NE(std::string(error.what()).find("OpenCL kernel 'scale' needs work-groups of 8 items, over its limit of 4"),
              std::string::npos) << error.what();
  }
  // The fixed-shape reductions take trees of 4 there: a sum of squares within float's bound for a
  // sum of n = 10,000 squares, n u sum|terms| (their terms are all positive).
  const auto values = testing::random_values<float>(10000, 5);
  double host = 0;
  for (float v : values) host += double(v) * v;
  const auto tensor = Tensor<float>::from_host(context, {values.size()}, values);
  EXPECT_NEAR(sum_of_squares(tensor), host, 10000 * 6e-8 * host);
}

}  // namespace
}  // namespace magicvo
