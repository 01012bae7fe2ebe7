// The gradient-check harness and `magicvo gradcheck`: every check passes on the device under test,
// the harness catches a wrong gradient, and the command fails, naming the layer, when a kernel is
// broken on purpose.
#include <gtest/gtest.h>

#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <sstream>

#include "gradcheck/checks.hpp"
#include "core/error.hpp"
#include "layers/activation.hpp"
#include "runtime/elementwise.hpp"
#include "runtime/kernel_sources.hpp"
#include "test_support.hpp"

namespace magicvo {
namespace {

TEST(GradCheck, EveryCheckPassesAndEveryTensorIsCheckedInDouble) {
  Context& context = testing::device();
  MAGICVO_REQUIRE(context.has_fp64(), "no cl_khr_fp64 on " << context.info().name);
  const GradCheckReport report = run_gradient_checks(context, "");
  EXPECT_TRUE(report.passed()) << format_gradient_report(report);
  for (const auto& [c, row] : report.rows) {
    EXPECT_GT(row.checked, 0u) << row.layer << " / " << row.tensor << " (" << c->description << ")";
    // With T = 1 there is no recurrence: weight_hh's gradient is zero by definition.
    const bool no_recurrence = c->description.find("input (1, 1,") != std::string::npos &&
                               row.tensor.find("weight_hh") != std::string::npos;
    if (!no_recurrence) {
      EXPECT_GT(row.max_gradient, 0.0) << row.layer << " / " << row.tensor << ": every checked gradient was zero";
    }
  }
  std::cout << format_gradient_report(report);
}

TEST(GradCheck, FloatChecksPassWhereTheyHavePoints) {
  const GradCheckReport report = run_gradient_checks(testing::device(), "conv", /*force_float=*/true);
  EXPECT_TRUE(report.passed()) << format_gradient_report(report);
  size_t conclusive = 0;
  for (const auto& [c, row] : report.rows) conclusive += row.conclusive();
  EXPECT_GE(conclusive, report.rows.size() - 2) << format_gradient_report(report);
}

TEST(GradCheck, HarnessCatchesAWrongGradient) {
  // y = 2x, but the "backward" claims dy/dx = 2.1.
  Context& context = testing::device();
  auto x = std::make_shared<Tensor<float>>(Tensor<float>::from_host(context, {5}, {1, 2, 3, 4, 5}));
  auto dx = std::make_shared<Tensor<float>>(context, Shape{5});
  auto y = std::make_shared<Tensor<float>>(context, Shape{5});
  Differentiable<float> f;
  f.layer = "wrong";
  f.tensors = {{"input", *x, *dx}};
  f.forward = [=] {
    y->copy_from(*x);
    bias_activation_forward<float>(*y, nullptr, 1, 5, false);  // identity
    return *y;
  };
  f.backward = [=](const Tensor<float>& dy) { dx->copy_from(dy); };  // right
  auto rows = check_gradients(f, GradCheckOptions<float>{});
  ASSERT_EQ(rows.size(), 1u);
  EXPECT_TRUE(rows[0].passed);
  EXPECT_EQ(rows[0].checked, 5u);
  f.backward = [=](const Tensor<float>& dy) {  // wrong by 10%
    dx->copy_from(dy);
    auto scaled = std::vector<float>(dx->download());
    for (auto& v : scaled) v *= 1.1f;
    dx->upload(scaled);
  };
  rows = check_gradients(f, GradCheckOptions<float>{});
  EXPECT_FALSE(rows[0].passed);
}

// The float tolerance has a real relative part: y = 0.05 x, and a backward 5e-3 off (10 % of the
// gradient's scale). The old rule, 1e-2 * max(|a|, |n|, 1), passed it; the round-off bound of this
// small function allows about 1e-4.
TEST(GradCheck, FloatToleranceCatchesASmallAbsoluteError) {
  Context& context = testing::device();
  auto x = std::make_shared<Tensor<float>>(Tensor<float>::from_host(context, {5}, {0.1f, -0.2f, 0.3f, 0.4f, -0.5f}));
  auto dx = std::make_shared<Tensor<float>>(context, Shape{5});
  auto y = std::make_shared<Tensor<float>>(context, Shape{5});
  Differentiable<float> f;
  f.layer = "scaled";
  f.tensors = {{"input", *x, *dx}};
  f.forward = [=] {
    y->copy_from(*x);
    scale(0.05f, *y, *y);
    return *y;
  };
  auto backward_off_by = [=](float offset) {
    return [=](const Tensor<float>& dy) {
      auto values = dy.download();
      for (auto& v : values) v = 0.05f * v + offset;
      dx->upload(values);
    };
  };
  f.backward = backward_off_by(0.0f);
  auto rows = check_gradients(f, GradCheckOptions<float>{});
  EXPECT_TRUE(rows[0].passed) << rows[0].max_abs_error << " allowed " << rows[0].max_allowed;
  EXPECT_LT(rows[0].max_allowed, 1e-3);
  f.backward = backward_off_by(5e-3f);
  rows = check_gradients(f, GradCheckOptions<float>{});
  EXPECT_FALSE(rows[0].passed) << rows[0].max_abs_error << " allowed " << rows[0].max_allowed;
}

TEST(GradCheck, UnknownLayerIsAnError) {
  try {
    run_gradient_checks(testing::device(), "no_such_layer");
    FAIL() << "an unknown layer ran";
  } catch (const Error& error) {
    EXPECT_NE(std::string(error.what()).find("'no_such_layer'"), std::string::npos);
    EXPECT_NE(std::string(error.what()).find("conv"), std::string::npos) << "known layers listed";
  }
}

// Writes every embedded kernel into a fresh folder, with `edit` applied to one of them.
std::string kernel_folder_with(const std::string& file, const std::string& from, const std::string& to) {
  namespace fs = std::filesystem;
  const fs::path folder = fs::temp_directory_path() / ("magicvo-broken-kernels-" + std::to_string(::getpid()));
  fs::create_directories(folder);
  for (const auto& [name, source] : embedded_kernel_sources()) {
    std::string text = source;
    if (name == file) {
      const size_t at = text.find(from);
      EXPECT_NE(at, std::string::npos) << "'" << from << "' not in kernels/" << file << ".cl";
      if (at != std::string::npos) text.replace(at, from.size(), to);
    }
    std::ofstream(folder / (name + ".cl")) << text;
  }
  return folder.string();
}

TEST(GradCheckCommand, PassesOnTheDevice) {
  std::string output;
  const int status = testing::run_command(std::string(MAGICVO_CLI_PATH) + " gradcheck --layer conv", output);
  EXPECT_EQ(status, 0) << output;
  EXPECT_NE(output.find(" 0 failed"), std::string::npos) << output;
}

// A report whose rows were all inconclusive verified nothing: it is a failure (the command used
// to exit 0). One conclusive, passing row makes it a pass; one failing row names itself.
TEST(GradCheck, NothingConclusiveIsAFailure) {
  const GradCheckCase some_case{"conv", "a problem", nullptr};
  GradCheckReport report;
  GradCheckRow skipped{"conv", "weight"};
  skipped.skipped = 24;
  report.rows = {{&some_case, skipped}, {&some_case, skipped}};
  EXPECT_NE(report.failure().find("no gradient check was conclusive"), std::string::npos) << report.failure();
  GradCheckRow checked{"conv", "bias"};
  checked.checked = 4;
  report.rows.push_back({&some_case, checked});
  EXPECT_EQ(report.failure(), "");
  checked.passed = false;
  report.rows.push_back({&some_case, checked});
  EXPECT_NE(report.failure().find("1 of 4 gradient checks FAILED:\n  conv / bias (a problem)"), std::string::npos)
      << report.failure();
}

TEST(GradCheckCommand, FailsAndNamesTheLayerWhenABackwardKernelIsBroken) {
  // col2im (the input gradient of every convolution) drops the last kernel column.
  const std::string folder = kernel_folder_with("conv", "for (int kw = 0; kw < KSIZE; ++kw)",
                                                "for (int kw = 0; kw < KSIZE - 1; ++kw)");
  std::string output;
  const int status = testing::run_command(
      "MAGICVO_KERNEL_DIR=" + folder + " " + MAGICVO_CLI_PATH + " gradcheck --layer conv", output);
  std::filesystem::remove_all(folder);
  EXPECT_NE(status, 0) << output;
  EXPECT_NE(output.find("FAILED"), std::string::npos) << output;
  EXPECT_NE(output.find("conv / input"), std::string::npos) << output;
  EXPECT_EQ(output.find("conv / weight"), std::string::npos) << "only the input gradient is broken:\n" << output;
}

TEST(GradCheckCommand, FailsWhenTheBiasGradientKernelIsBroken) {
  // bias_grad leaves the first image out of every channel's sum.
  const std::string folder =
      kernel_folder_with("activation", "for (int n = 0; n < batch; ++n) {", "for (int n = 1; n < batch; ++n) {");
  std::string output;
  const int status = testing::run_command(
      "MAGICVO_KERNEL_DIR=" + folder + " " + MAGICVO_CLI_PATH + " gradcheck --layer bias_leaky_relu", output);
  std::filesystem::remove_all(folder);
  EXPECT_NE(status, 0) << output;
  EXPECT_NE(output.find("bias_leaky_relu / bias"), std::string::npos) << output;
}

}  // namespace
}  // namespace magicvo
