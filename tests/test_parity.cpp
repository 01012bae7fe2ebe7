// Parity with PyTorch: scripts/torch_magicvo.py builds the same MagicVO in PyTorch (float64),
// takes one training step (forward, the loss of equation 5, backward, clip_grad_norm_, Adagrad)
// and writes everything to HDF5; this test loads the weights, replays the step on the device and
// compares the outputs, the loss, every gradient, the gradient norm and the parameters after the
// step. Skipped, with a message, where python3-torch or python3-h5py is not installed.
//
// Tolerances (each difference relative to the largest magnitude of the compared tensor):
//   double: 1e-12 for outputs, loss, gradients and norm; float: 1e-5 for outputs and loss, 1e-4 for
//   gradients. Two implementations summing n products in another order differ by about
//   lambda sqrt(n) u sum|terms| (the probabilistic bound of Higham and Mary, lambda ~ 10); the
//   longest sums here are conv1's weight gradient, n = B T 32 64 = 12,288 positions, so
//   10 * 111 * u * sum|terms|: 1.2e-13 (double, u = 1.1e-16) and 6.6e-5 (float, u = 6e-8) of
//   sum|terms|, which the tolerances allow to be up to 8 times (double) and 1.5 times (float) the
//   tensor's largest value. The parameters after the step are held to a bound of their own, per
//   element, from Adagrad's sensitivity (see replay).
// The figures seen are printed.
#include <gtest/gtest.h>

#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <limits>

#include <fmt/format.h>

#include "trainers/config.hpp"
#include "core/error.hpp"
#include "io/state_io.hpp"
#include "trainers/training_step.hpp"
#include "optim/grad_clip.hpp"
#include "trainers/torch_baseline.hpp"
#include "test_support.hpp"

namespace magicvo {
namespace {

struct ParityRun {
  ModelConfig model;
  size_t batch = 2, steps = 3;
  double rotation_weight = 100, lr = 1e-2, max_norm = 0.5;
  ClipScope clip_scope = ClipScope::kAll;
};

// `branches`: an HDF5 file of the replay's activation signs, which the reference's LeakyReLUs follow.
std::string parity_file(const ParityRun& run, const std::string& branches = "") {
  std::string output;
  if (testing::run_command("/usr/bin/python3 -c 'import torch, h5py'", output) != 0) return "";
  const std::string stem = (std::filesystem::temp_directory_path() /
                            ("magicvo-parity-" + std::to_string(::getpid()) + (branches.empty() ? "" : "-followed")))
                               .string();
  const std::string path = stem + ".h5";
  // The run as a configuration file, which the script reads as `magicvo` would.
  Config config;
  config.model = run.model;
  config.loss.rotation_weight = run.rotation_weight;
  config.optimizer.learning_rate = run.lr;
  config.clip = ClipConfig{run.max_norm, run.clip_scope};
  const std::string command =
      fmt::format("/usr/bin/python3 {}/scripts/torch_magicvo.py parity --out {} --seed 3 {}{}", MAGICVO_SOURCE_DIR, path,
                  torch_magicvo_arguments(config, run.batch, run.steps, stem + ".yaml"),
                  branches.empty() ? "" : " --branches " + branches);
  EXPECT_EQ(testing::run_command(command, output), 0) << command << "\n" << output;
  std::filesystem::remove(stem + ".yaml");
  return path;
}

// max |a - b| / max(max |b|, tiny)
template <typename T>
double relative_difference(const std::vector<T>& a, const std::vector<double>& b) {
  double diff = 0, scale = 1e-300;
  for (size_t i = 0; i < b.size(); ++i) {
    diff = std::max(diff, std::abs(double(a[i]) - b[i]));
    scale = std::max(scale, std::abs(b[i]));
  }
  return diff / scale;
}

template <typename T>
void replay(const std::string& path, const ParityRun& run, double output_tol, double grad_tol) {
  Context& context = testing::device();
  const Hdf5File file(path, Hdf5File::Mode::kRead);
  if (file.exists("/branches_against")) {  // torch_magicvo.py parity writes it, with or without --branches
    const double against = file.read<double>("/branches_against")[0], farthest = file.read<double>("/branches_farthest")[0];
    std::printf("parity: the replay took %.0f LeakyReLU branch(es) against the reference's sign, the farthest from 0 "
                "at %.2e of its layer's largest input\n", against, farthest);
    EXPECT_LE(farthest, output_tol) << "a branch taken against the reference's sign where rounding cannot decide it";
  }
  MagicVO<T> model(context, run.model);
  load_state(file, "/params", model.state());
  const Shape frames_shape = {run.batch, run.steps + 1, run.model.frame_channels, run.model.input_height,
                              run.model.input_width};
  auto frames = Tensor<T>::from_host(context, frames_shape, file.read_exactly<T>("/frames", frames_shape));
  auto target = Tensor<T>::from_host(context, {run.batch, run.steps, 6},
                                     file.read_exactly<T>("/target", {run.batch, run.steps, 6}));
  RandomStream stream{1, 0};
  OptimizerConfig adagrad;
  adagrad.learning_rate = run.lr;
  auto optimizer = make_optimizer<T>(adagrad, model.parameters());

  model.zero_grad();
  const Tensor<T>& pose = model.forward(frames, Pass::training_with(stream));
  const double output_difference = relative_difference(pose.download(), file.read<double>("/output"));
  Tensor<T> dpose(context, pose.shape());
  const double loss = pose_loss(pose, target, run.rotation_weight, dpose);
  const double torch_loss = file.read<double>("/loss")[0];
  model.backward(dpose);
  double worst_grad = 0;
  std::string worst_name;
  for (auto* p : model.parameters()) {
    const double d = relative_difference(p->grad.download(), file.read<double>("/grads/" + p->name));
    EXPECT_LE(d, grad_tol) << "gradient of " << p->name;
    if (d > worst_grad) worst_grad = d, worst_name = p->name;
  }
  ClipConfig clip{run.max_norm, run.clip_scope};
  const double norm = clip_grad_norm(clipped_parameters(model, clip), clip.max_norm);
  const double torch_norm = file.read<double>("/grad_norm")[0];
  optimizer->step();

  // The updated parameters, each against a bound of its own. Adagrad's first step from a zero sum
  // is p' = p - lr * h / (|h| + eps), h = c * g the clipped gradient (c = max_norm / (norm + 1e-6)
  // when the norm is over max_norm, else 1; 1 outside the clipped set). Its sensitivity to h is
  // lr * eps / (|h| + eps)^2: nothing for a large gradient, lr / eps (1e8 lr) for one near zero, whose
  // sign rounding decides (DeepVO's conv biases before batch norm: their true gradient is 0). The
  // error in h is at most 2 * grad_tol * c * max|g| (the gradient's, checked above to grad_tol of
  // the tensor's largest, and the coefficient's, the norm's grad_tol). Then the arithmetic: each
  // side rounds the update lr h / (sqrt(h^2) + eps) six times (c g, the square, the root, + eps, the
  // division, lr x), 6 u of lr, and the subtraction once, u of |p'| <= |p| + lr; in float the
  // parameter's load from the float64 file adds u |p|. Both sides: 2 (6 u lr + u (|p| + lr)) + u |p|.
  // So element i is held to
  //   2 lr eps grad_tol c max|g| / (c |g_i| + eps)^2 + u (3 |p_i| + 14 lr),
  // u the unit roundoff of T (float's when it is float: PyTorch's side is float64, its share is less).
  // A bound from measurements would not do: one machine saw 0.73e-12 where another saw 3.1e-12.
  const ParameterList<T> in_clip = clipped_parameters(model, clip);
  const double clip_coefficient =
      clip.max_norm > 0 && torch_norm > clip.max_norm ? clip.max_norm / (torch_norm + 1e-6) : 1.0;
  const double u = std::numeric_limits<T>::epsilon() / 2, lr = adagrad.learning_rate, eps = adagrad.adagrad_eps;
  double worst_param = 0;  // the largest difference as a share of its bound
  std::string worst_param_name;
  size_t undecided = 0;  // elements whose bound is 2 lr or more: any two updates agree that well, rounding decides
  for (auto* p : model.parameters()) {
    const auto after = p->value.download();
    const auto before = file.read<double>("/params/" + p->name);
    const auto want = file.read<double>("/params_after/" + p->name);
    const auto grad = file.read<double>("/grads/" + p->name);
    const double c = std::find(in_clip.begin(), in_clip.end(), p) != in_clip.end() ? clip_coefficient : 1.0;
    double grad_scale = 0;
    for (double g : grad) grad_scale = std::max(grad_scale, std::abs(g));
    size_t failures = 0;
    for (size_t i = 0; i < want.size(); ++i) {
      const double h = c * std::abs(grad[i]);
      const double bound = 2 * lr * eps * grad_tol * c * grad_scale / ((h + eps) * (h + eps)) +
                           u * (3 * std::abs(before[i]) + 14 * lr);
      if (bound >= 2 * lr) ++undecided;
      const double share = std::abs(double(after[i]) - want[i]) / bound;
      if (share > worst_param) worst_param = share, worst_param_name = p->name;
      if (share > 1 && failures++ < 3)
        ADD_FAILURE() << p->name << "[" << i << "] after the step: " << double(after[i]) << " against " << want[i]
                      << " (gradient " << grad[i] << "), bound " << bound;
    }
  }
  // The batch norms' running statistics after the training pass (DeepVO), relative to their scale.
  double worst_buffer = 0;
  for (const auto& b : model.buffers()) {
    const double d = relative_difference(b.value->download(), file.read<double>("/params_after/" + b.name));
    EXPECT_LE(d, output_tol) << "buffer " << b.name;
    worst_buffer = std::max(worst_buffer, d);
  }
  const char* precision = std::is_same_v<T, double> ? "double" : "float";
  std::printf("parity (%s): output %.2e, loss %.2e, worst gradient %.2e (%s), norm %.2e, params after step %.2f of "
              "their bound (%s; %zu elements with a gradient so near zero that rounding decides), buffers %.2e\n",
              precision, output_difference, std::abs(loss - torch_loss) / std::abs(torch_loss), worst_grad,
              worst_name.c_str(), std::abs(norm - torch_norm) / torch_norm, worst_param, worst_param_name.c_str(),
              undecided, worst_buffer);
  EXPECT_LE(output_difference, output_tol);
  EXPECT_LE(std::abs(loss - torch_loss), output_tol * std::abs(torch_loss));
  EXPECT_LE(std::abs(norm - torch_norm), grad_tol * torch_norm);

  // The library's training_step gives the same parameters as the steps above.
  MagicVO<T> again(context, run.model);
  load_state(file, "/params", again.state());
  auto optimizer2 = make_optimizer<T>(adagrad, again.parameters());
  RandomStream stream2{1, 0};
  StepBuffers<T> buffers;
  const StepResult result = training_step(again, buffers, *optimizer2, frames, target, stream2, LossConfig{run.rotation_weight}, clip);
  EXPECT_EQ(result.loss, loss);
  EXPECT_EQ(result.grad_norm, norm);
  for (size_t i = 0; i < model.state().size(); ++i)
    EXPECT_EQ(again.state()[i].value->download(), model.state()[i].value->download()) << model.state()[i].name;
}

ParityRun reduced_run() {
  // The CI configuration: small input, narrow encoder (with conv6_1), small Bi-LSTM.
  ParityRun run;
  run.model.input_height = 64;
  run.model.input_width = 128;
  run.model.encoder.width_multiplier = 1.0 / 16;
  run.model.encoder.conv6_1 = true;
  run.model.lstm_hidden = 12;
  run.model.lstm_layers = 2;
  run.model.head_hidden = 10;
  run.model.lstm_dropout = 0;  // PyTorch's dropout masks come from its own generator
  run.model.head_dropout = 0;
  return run;
}

// The signs of every LeakyReLU output of the replay's forward pass (the model's
// append_activation_signs), written to an HDF5 file for the reference to follow.
template <typename T>
std::string replay_branches(const std::string& path, const ParityRun& run) {
  Context& context = testing::device();
  const Hdf5File file(path, Hdf5File::Mode::kRead);
  MagicVO<T> model(context, run.model);
  load_state(file, "/params", model.state());
  const Shape frames_shape = {run.batch, run.steps + 1, run.model.frame_channels, run.model.input_height,
                              run.model.input_width};
  auto frames = Tensor<T>::from_host(context, frames_shape, file.read_exactly<T>("/frames", frames_shape));
  RandomStream stream{1, 0};
  model.forward(frames, Pass::training_with(stream));
  std::vector<uint8_t> signs;
  model.append_activation_signs(signs);
  const std::string out = path.substr(0, path.size() - 3) + "-branches.h5";
  Hdf5File branches(out, Hdf5File::Mode::kCreate);
  branches.write<uint8_t>("/signs", {signs.size()}, signs);
  branches.close();
  return out;
}

// Writes the parity file for `run`, replays it in T and removes it. A LeakyReLU's input within
// rounding of 0 takes the branch rounding picks, and there the two sides' gradients would differ
// by (1 - slope) of a term whatever the kernels' accuracy (DeepVO's float replay on PoCL's sse2 and
// avx builtins: conv5_1.1's bias 2.9e-2 off, from one batch-norm output of 4e-7). So the
// reference is computed twice: once to get the weights and inputs, then again with every
// LeakyReLU taking the branch this replay's forward took, and the replay is held to that. A branch
// taken against the reference's own sign is allowed only where rounding could decide it: its input
// within output_tol of the layer's largest input (replay checks).
template <typename T>
void check_parity(const ParityRun& run, double output_tol, double grad_tol) {
  if (std::is_same_v<T, double>) MAGICVO_REQUIRE(testing::device().has_fp64(), "no cl_khr_fp64");
  const std::string path = parity_file(run);
  MAGICVO_REQUIRE(!path.empty(), "python3-torch or python3-h5py is not installed (apt-get install python3-torch python3-h5py)");
  const std::string branches = replay_branches<T>(path, run);
  const std::string followed = parity_file(run, branches);
  replay<T>(followed, run, output_tol, grad_tol);
  for (const std::string& file : {path, branches, followed}) std::filesystem::remove(file);
}

ParityRun clipping_the_lstm(ParityRun run) {
  run.clip_scope = ClipScope::kLstm;
  return run;
}

// DeepVO (configs/deepvo.yaml's architecture, reduced): FlowNetS-BN in training mode (the batch's
// statistics, the running ones updated), a unidirectional 2-layer LSTM, one linear layer.
ParityRun reduced_deepvo_run() {
  ParityRun run = reduced_run();
  run.model.encoder.conv6_1 = false;
  run.model.encoder.batch_norm = true;
  run.model.lstm_bidirectional = false;
  run.model.head_hidden = 0;
  return run;
}

TEST(PyTorchParity, OneAdagradStepWithClippingMatchesInDouble) { check_parity<double>(reduced_run(), 1e-12, 1e-12); }
TEST(PyTorchParity, OneAdagradStepMatchesInFloat) { check_parity<float>(clipping_the_lstm(reduced_run()), 1e-5, 1e-4); }
TEST(PyTorchParity, DeepVoOneAdagradStepWithClippingMatchesInDouble) {
  check_parity<double>(reduced_deepvo_run(), 1e-12, 1e-12);
}
TEST(PyTorchParity, DeepVoOneAdagradStepMatchesInFloat) {
  check_parity<float>(clipping_the_lstm(reduced_deepvo_run()), 1e-5, 1e-4);
}

// The paper's full size (FlowNetS widths at 192x640, 2x1000 Bi-LSTM, B = 1, T = 6, float): about
// 2.4 GB of parity data and a few minutes on a CPU, so it runs only when asked:
//   MAGICVO_PARITY_FULL=1 build/tests/magicvo_tests --gtest_filter=PyTorchParity.PaperSize
TEST(PyTorchParity, PaperSize) {
  if (!std::getenv("MAGICVO_PARITY_FULL")) GTEST_SKIP() << "set MAGICVO_PARITY_FULL=1 to run parity at the paper's size";
  ParityRun run;  // ModelConfig's defaults are the paper's
  run.batch = 1;
  run.steps = 6;
  run.model.lstm_dropout = run.model.head_dropout = 0;
  run.lr = 1e-3;
  run.max_norm = 1.0;
  run.clip_scope = ClipScope::kLstm;
  const std::string path = parity_file(run);
  MAGICVO_REQUIRE(!path.empty(), "python3-torch or python3-h5py is not installed");
  replay<float>(path, run, 1e-4, 1e-3);  // float against float64 over 30,720-long sums: looser than the reduced run
  std::filesystem::remove(path);
}

TEST(ParameterIo, MismatchesAreListedByName) {
  Context& context = testing::device();
  const std::string path = (std::filesystem::temp_directory_path() / "magicvo-params-mismatch.h5").string();
  {
    Hdf5File file(path, Hdf5File::Mode::kCreate);
    file.write<float>("/params/fc.0.weight", {3, 4}, std::vector<float>(12, 1.0f));
    file.write<float>("/params/extra", {1}, {0.0f});
    file.close();
  }
  PoseHead<float> head(context, "fc", 4, 5);
  const Hdf5File file(path, Hdf5File::Mode::kRead);
  try {
    load_state(file, "/params", head.state());
    FAIL() << "mismatched parameters loaded";
  } catch (const Error& error) {
    const std::string message = error.what();
    EXPECT_NE(message.find("wrong shape: /params/fc.0.weight is (3, 4) in the file, the model's is (5, 4)"),
              std::string::npos) << message;
    EXPECT_NE(message.find("missing: /params/fc.0.bias"), std::string::npos) << message;
    EXPECT_NE(message.find("not in the model: /params/extra"), std::string::npos) << message;
    EXPECT_NE(message.find(path), std::string::npos) << message;
  }
  std::filesystem::remove(path);
}

}  // namespace
}  // namespace magicvo
