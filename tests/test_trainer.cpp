// The trainer: exact resume, a save killed half-way, NaN stops, signals, the logs and plot of a
// run whose loss falls, pretrained FlowNetS weights converted from a PyTorch checkpoint.
#include <gtest/gtest.h>

#include <signal.h>
#include <fcntl.h>
#include <sys/wait.h>
#include <unistd.h>

#include <chrono>
#include <filesystem>
#include <fstream>
#include <sstream>
#include <thread>

#include "config/config.hpp"
#include "core/error.hpp"
#include "datasets/synth.hpp"
#include "io/checkpoint.hpp"
#include "io/hdf5.hpp"
#include "io/parameter_io.hpp"
#include "trainers/trainer.hpp"
#include "test_support.hpp"

namespace magicvo {
namespace {

namespace fs = std::filesystem;

const std::string kTinyConfig = std::string(MAGICVO_SOURCE_DIR) + "/configs/tiny.yaml";

fs::path scratch(const std::string& name) {
  const fs::path path = fs::temp_directory_path() / ("magicvo-trainer-" + name + "-" + std::to_string(::getpid()));
  fs::remove_all(path);
  fs::create_directories(path);
  return path;
}

// Training sequence 00 (60 frames) and validation sequence 01 (40 frames) at the tiny size.
const std::string& dataset() {
  static const std::string root = [] {
    const fs::path r = scratch("data");
    render_sequence(r.string(), "00", generate_car_trajectory({60, 1, 10.0}), {128, 64, 1, 1, 0});
    render_sequence(r.string(), "01", generate_car_trajectory({40, 2, 10.0}), {128, 64, 2, 1, 0});
    return r.string();
  }();
  return root;
}

TrainResult train(const std::string& out, size_t max_steps, const std::string& resume = "",
                  const std::string& config = kTinyConfig) {
  TrainOptions options;
  options.config = config;
  options.data = dataset();
  options.out = out;
  options.max_steps = max_steps;
  options.resume = resume;
  options.quiet = true;
  return run_training(options);
}

// Every dataset of /model and /optimizer, and the stream and loader state.
std::map<std::string, std::vector<double>> contents(const std::string& checkpoint) {
  const Hdf5File file(checkpoint, Hdf5File::Mode::kRead);
  std::map<std::string, std::vector<double>> out;
  std::function<void(const std::string&)> walk = [&](const std::string& group) {
    for (const auto& name : file.list(group)) {
      const std::string path = group + "/" + name;
      if (path == "/config" || path == "/optimizer/type") continue;
      bool is_group = true;
      try {
        out[path] = file.read<double>(path);
        is_group = false;
      } catch (const Error&) {
      }
      if (is_group) walk(path);
    }
  };
  for (const char* group : {"/model", "/optimizer", "/rng", "/loader", "/train"}) walk(group);
  return out;
}

TEST(Trainer, ResumingGivesBitwiseTheSameRun) {
  // 14 steps straight, against 7 + checkpoint + resume + 7; the epoch boundary (10 steps) and its
  // validation fall in the second half.
  const fs::path straight = scratch("straight"), split = scratch("split");
  train(straight.string(), 14);
  const TrainResult half = train(split.string(), 7);
  EXPECT_TRUE(half.interrupted);
  const TrainResult resumed = train(split.string(), 7, (split / "last.h5").string());
  EXPECT_EQ(resumed.steps, 14u);
  const auto a = contents((straight / "last.h5").string()), b = contents((split / "last.h5").string());
  ASSERT_EQ(a.size(), b.size());
  size_t compared = 0;
  for (const auto& [name, values] : a) {
    ASSERT_TRUE(b.count(name)) << name;
    EXPECT_EQ(values, b.at(name)) << name << " differs after resuming";
    compared += values.size();
  }
  EXPECT_GT(compared, 2 * 84122u) << "parameters and optimizer state were compared";
  EXPECT_EQ(a.at("/rng/offset"), b.at("/rng/offset"));
  EXPECT_EQ(a.at("/loader/window"), b.at("/loader/window"));
  // The log of the resumed run continues the first half's.
  std::ifstream log(split / "train_log.csv");
  size_t lines = 0;
  for (std::string line; std::getline(log, line);) ++lines;
  EXPECT_EQ(lines, 1u + 14u);
}

TEST(Trainer, ARunLogsItsStepsAndItsLossFalls) {
  const fs::path out = scratch("run");
  const TrainResult result = train(out.string(), 40);
  EXPECT_EQ(result.steps, 40u);
  std::ifstream log(out / "train_log.csv");
  std::string header;
  std::getline(log, header);
  EXPECT_EQ(header, "step,epoch,loss,grad_norm,pairs_per_second,seconds,learning_rate");
  std::vector<double> losses;
  for (std::string line; std::getline(log, line);) {
    double step, epoch, loss;
    ASSERT_EQ(std::sscanf(line.c_str(), "%lf,%lf,%lf", &step, &epoch, &loss), 3) << line;
    losses.push_back(loss);
  }
  ASSERT_EQ(losses.size(), 40u);
  double first = 0, last = 0;
  for (int i = 0; i < 10; ++i) first += losses[i], last += losses[30 + i];
  std::printf("mean training loss, steps 1-10: %.4f, steps 31-40: %.4f\n", first / 10, last / 10);
  EXPECT_LT(last, 0.5 * first);
  EXPECT_TRUE(fs::exists(out / "loss.png"));
  EXPECT_TRUE(fs::exists(out / "best.h5"));
  std::ifstream validation(out / "validation_log.csv");
  size_t rows = 0;
  for (std::string line; std::getline(validation, line);) ++rows;
  EXPECT_EQ(rows, 1u + 4u);  // header + epochs 1..4 (10 steps each)
}

// Runs `magicvo <arguments>` in a child process with extra environment; returns its pid.
pid_t spawn(const std::vector<std::string>& arguments, const std::vector<std::string>& environment,
            const std::string& output_file) {
  const pid_t pid = fork();
  if (pid == 0) {
    for (const auto& e : environment) putenv(const_cast<char*>(e.c_str()));
    const int fd = ::open(output_file.c_str(), O_WRONLY | O_CREAT | O_TRUNC, 0644);
    dup2(fd, 1);
    dup2(fd, 2);
    std::vector<char*> argv = {const_cast<char*>(MAGICVO_CLI_PATH)};
    for (const auto& a : arguments) argv.push_back(const_cast<char*>(a.c_str()));
    argv.push_back(nullptr);
    execv(MAGICVO_CLI_PATH, argv.data());
    _exit(127);
  }
  return pid;
}

std::string read_file(const fs::path& path) {
  std::ifstream file(path);
  return std::string(std::istreambuf_iterator<char>(file), {});
}

template <typename Condition>
bool wait_for(Condition condition, double seconds) {
  const auto deadline = std::chrono::steady_clock::now() + std::chrono::duration<double>(seconds);
  while (std::chrono::steady_clock::now() < deadline) {
    if (condition()) return true;
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
  }
  return false;
}

TEST(Trainer, AProcessKilledDuringASaveLeavesThePreviousCheckpointLoadable) {
  const fs::path out = scratch("killed");
  // Every save pauses half-way for 1.5 s (MAGICVO_CHECKPOINT_PAUSE_MS): kill the process during
  // the second write of last.h5, once the first one is complete.
  const pid_t pid = spawn({"train", "--config", kTinyConfig, "--data", dataset(), "--out", out.string(), "--quiet"},
                          {"MAGICVO_CHECKPOINT_PAUSE_MS=1500"}, (out / "output.txt").string());
  ASSERT_GT(pid, 0);
  const bool first = wait_for([&] { return fs::exists(out / "last.h5"); }, 120);
  ASSERT_TRUE(first) << read_file(out / "output.txt");
  const std::string temporary = ".last.h5.tmp-" + std::to_string(pid);
  const bool writing = wait_for([&] { return fs::exists(out / temporary); }, 120);
  ASSERT_TRUE(writing) << read_file(out / "output.txt");
  std::this_thread::sleep_for(std::chrono::milliseconds(300));  // inside the pause
  kill(pid, SIGKILL);
  int status = 0;
  waitpid(pid, &status, 0);
  EXPECT_TRUE(WIFSIGNALED(status));
  EXPECT_TRUE(fs::exists(out / temporary)) << "the half-written file is left under its temporary name";
  const TrainingState state = read_checkpoint_state((out / "last.h5").string());
  EXPECT_EQ(state.step, 10u);  // the epoch-end checkpoint, whole
  const Config config = load_config(kTinyConfig);
  MagicVO<float> model(testing::device(), config.model);
  EXPECT_NO_THROW(load_checkpoint<float>((out / "last.h5").string(), model, nullptr));
}

TEST(Trainer, SigintFinishesTheStepWritesACheckpointAndExitsZero) {
  const fs::path out = scratch("sigint");
  const pid_t pid = spawn({"train", "--config", kTinyConfig, "--data", dataset(), "--out", out.string(), "--quiet"}, {},
                          (out / "output.txt").string());
  ASSERT_TRUE(wait_for([&] { return fs::exists(out / "last.h5"); }, 120)) << read_file(out / "output.txt");
  kill(pid, SIGINT);
  int status = 0;
  waitpid(pid, &status, 0);
  const std::string output = read_file(out / "output.txt");
  ASSERT_TRUE(WIFEXITED(status)) << output;
  EXPECT_EQ(WEXITSTATUS(status), 0) << output;
  EXPECT_NE(output.find("stopped by signal 2 after step"), std::string::npos) << output;
  EXPECT_NE(output.find((out / "last.h5").string()), std::string::npos) << output;
  const TrainingState state = read_checkpoint_state((out / "last.h5").string());
  EXPECT_GE(state.step, 10u);
}

TEST(Trainer, ANonFiniteLossStopsTheRunNamingStepAndTensor) {
  const fs::path out = scratch("nan");
  // SGD at an absurd learning rate without clipping: the weights blow up within a few steps.
  std::string text = read_file(kTinyConfig);
  text.replace(text.find("optimizer:"), std::string::npos,
               "optimizer:\n  type: sgd\n  learning_rate: 1.0e+12\nclip:\n  max_norm: 0\ntrain:\n  checkpoint_every: 1\n");
  const fs::path config = out / "exploding.yaml";
  std::ofstream(config) << text;
  std::string output;
  const int status = testing::run_command(fmt::format("{} train --config {} --data {} --out {} --quiet", MAGICVO_CLI_PATH,
                                                      config.string(), dataset(), (out / "run").string()),
                                          output);
  EXPECT_NE(status, 0) << output;
  EXPECT_NE(output.find("step "), std::string::npos) << output;
  EXPECT_NE(output.find("tensor: "), std::string::npos) << output;
  EXPECT_NE(output.find("not finite"), std::string::npos) << output;
  // Whatever checkpoint was written holds finite weights and loads.
  if (fs::exists(out / "run" / "last.h5")) {
    const Config c = load_config(config.string());
    MagicVO<float> model(testing::device(), c.model);
    EXPECT_NO_THROW(load_checkpoint<float>((out / "run" / "last.h5").string(), model, nullptr));
    for (auto* p : model.parameters())
      for (float v : p->value.download()) ASSERT_TRUE(std::isfinite(v)) << p->name;
  }
}

TEST(Checkpoint, MismatchesAndVersionsAreNamed) {
  const fs::path out = scratch("mismatch");
  train(out.string(), 2);
  Config other = load_config(kTinyConfig);
  other.model.lstm_hidden = 20;
  MagicVO<float> model(testing::device(), other.model);
  try {
    load_checkpoint<float>((out / "last.h5").string(), model, nullptr);
    FAIL() << "a checkpoint of another architecture loaded";
  } catch (const Error& error) {
    const std::string message = error.what();
    EXPECT_NE(message.find("wrong shape: /model/lstm.weight_ih_l0"), std::string::npos) << message;
  }
  {
    Hdf5File file((out / "bad.h5").string(), Hdf5File::Mode::kCreate);
    file.write<int64_t>("/format_version", {1}, {99});
  }
  try {
    read_checkpoint_state((out / "bad.h5").string());
    FAIL();
  } catch (const Error& error) {
    EXPECT_NE(std::string(error.what()).find("format version 99"), std::string::npos) << error.what();
  }
}

// With model.standardize_pose (as the demo), the head's statistics are the training split's,
// computed here from the poses file with Eigen (translation, and the yaw of R = Ry Rx Rz as
// atan2(R02, R22)), and a checkpoint carries them into a fresh model.
TEST(Checkpoint, CarriesTheHeadsOutputStandardisation) {
  const fs::path out = scratch("standardised");
  std::string text = read_file(kTinyConfig);
  text.replace(text.find("model:\n"), 7, "model:\n  standardize_pose: true\n");
  const fs::path config = out / "standardised.yaml";
  std::ofstream(config) << text;
  ASSERT_TRUE(load_config(config.string()).model.standardize_pose);
  train((out / "run").string(), 2, "", config.string());
  const fs::path checkpoint = out / "run" / "last.h5";
  std::ifstream poses_file(fs::path(dataset()) / "poses" / "00.txt");
  std::vector<Eigen::Matrix4d> poses;
  for (std::string line; std::getline(poses_file, line);) {
    std::istringstream fields(line);
    Eigen::Matrix4d pose = Eigen::Matrix4d::Identity();
    for (int i = 0; i < 12; ++i) fields >> pose(i / 4, i % 4);
    poses.push_back(pose);
  }
  ASSERT_EQ(poses.size(), 60u);
  std::vector<std::array<double, 4>> motions;  // tx, ty, tz, yaw
  for (size_t i = 0; i + 1 < poses.size(); ++i) {
    const Eigen::Matrix4d relative = poses[i].inverse() * poses[i + 1];
    motions.push_back({relative(0, 3), relative(1, 3), relative(2, 3), std::atan2(relative(0, 2), relative(2, 2))});
  }
  const Hdf5File file(checkpoint.string(), Hdf5File::Mode::kRead);
  const auto stored_mean = file.read<double>("/normalization/pose_mean");
  const auto stored_std = file.read<double>("/normalization/pose_std");
  ASSERT_EQ(stored_mean.size(), 6u);
  ASSERT_EQ(stored_std.size(), 6u);
  const size_t component[4] = {0, 1, 2, 4};
  for (size_t c = 0; c < 4; ++c) {
    double mean = 0, squares = 0;
    for (const auto& m : motions) mean += m[c] / motions.size();
    for (const auto& m : motions) squares += (m[c] - mean) * (m[c] - mean) / motions.size();
    EXPECT_NEAR(stored_mean[component[c]], mean, 1e-9) << "component " << component[c];
    EXPECT_NEAR(stored_std[component[c]], std::sqrt(squares), 1e-9) << "component " << component[c];
  }
  EXPECT_GT(stored_std[2], 0.01);  // the rendered car moves: a real spread, not the identity's 1
  EXPECT_LT(stored_std[2], 0.9);

  MagicVO<float> model(testing::device(), load_config(config.string()).model);
  load_checkpoint<float>(checkpoint.string(), model, nullptr);
  for (size_t k = 0; k < 6; ++k) {
    EXPECT_EQ(model.head().output_mean()[k], stored_mean[k]);
    EXPECT_EQ(model.head().output_std()[k], stored_std[k]);
  }
}

TEST(Pretrained, FlowNetPytorchCheckpointsConvertAndLoadByName) {
  std::string output;
  if (testing::run_command("/usr/bin/python3 -c 'import torch, h5py'", output) != 0)
    GTEST_SKIP() << "python3-torch or python3-h5py is not installed";
  const fs::path out = scratch("pretrained");
  const Config config = load_config(kTinyConfig);
  // A FlowNetS-shaped checkpoint at the tiny widths, as FlowNetPytorch saves it (.pth.tar with a
  // state_dict, decoder keys included), once plain and once with batch norm; the script also
  // writes the weights the encoder must end up with.
  const std::string script = fmt::format(R"(
import torch, h5py
torch.manual_seed(0)
layers = [("conv1",6,4,7),("conv2",4,8,5),("conv3",8,16,5),("conv3_1",16,16,3),("conv4",16,32,3),
          ("conv4_1",32,32,3),("conv5",32,32,3),("conv5_1",32,32,3),("conv6",32,64,3),("conv6_1",64,64,3)]
for bn in (0, 1):
    sd, expect = {{}}, {{}}
    for name, i, o, k in layers:
        w = torch.randn(o, i, k, k)
        sd[name + ".0.weight"] = w
        if bn:
            g, b, m, v = torch.rand(o) + 0.5, torch.randn(o), torch.randn(o), torch.rand(o) + 0.5
            sd.update({{name + ".1.weight": g, name + ".1.bias": b, name + ".1.running_mean": m, name + ".1.running_var": v,
                       name + ".1.num_batches_tracked": torch.tensor(7)}})
            s = g / torch.sqrt(v + 1e-5)
            expect[name + ".0.weight"], expect[name + ".0.bias"] = w * s.reshape(-1, 1, 1, 1), b - m * s
        else:
            sd[name + ".0.bias"] = torch.randn(o)
            expect[name + ".0.weight"], expect[name + ".0.bias"] = w, sd[name + ".0.bias"]
    sd["predict_flow6.weight"] = torch.randn(2, 64, 3, 3)  # a decoder key, ignored
    torch.save({{"epoch": 3, "arch": "flownets", "state_dict": sd}}, "{0}/flownets_%d.pth.tar" % bn)
    with h5py.File("{0}/expected_%d.h5" % bn, "w") as f:
        for key, value in expect.items():
            f[key] = value.numpy()
)",
                                         out.string());
  std::ofstream(out / "make.py") << script;
  ASSERT_EQ(testing::run_command("/usr/bin/python3 " + (out / "make.py").string(), output), 0) << output;
  for (int bn : {0, 1}) {
    const std::string converted = (out / fmt::format("flownets_{}.h5", bn)).string();
    ASSERT_EQ(testing::run_command(fmt::format("/usr/bin/python3 {}/scripts/convert_flownet.py {}/flownets_{}.pth.tar {}",
                                               MAGICVO_SOURCE_DIR, out.string(), bn, converted),
                                   output),
              0)
        << output;
    // Train one step from it with the encoder frozen: the encoder keeps exactly the converted weights.
    TrainOptions options;
    options.config = kTinyConfig;
    options.data = dataset();
    options.out = (out / fmt::format("run_{}", bn)).string();
    options.pretrained = converted;
    options.freeze_encoder = true;
    options.max_steps = 1;
    options.quiet = true;
    run_training(options);
    const Hdf5File checkpoint(options.out + "/last.h5", Hdf5File::Mode::kRead);
    const Hdf5File expected((out / fmt::format("expected_{}.h5", bn)).string(), Hdf5File::Mode::kRead);
    for (const char* name : {"conv1.0.weight", "conv1.0.bias", "conv3_1.0.weight", "conv6.0.bias"}) {
      const auto got = checkpoint.read<double>(std::string("/model/") + name);
      const auto want = expected.read<double>(std::string("/") + name);
      ASSERT_EQ(got.size(), want.size()) << name;
      for (size_t i = 0; i < got.size(); ++i) EXPECT_NEAR(got[i], want[i], 1e-5 * (1 + std::abs(want[i]))) << name;
    }
  }
  // A wrong shape is a clear error.
  Config wide = config;
  wide.model.encoder.width_multiplier = 0.125;
  MagicVO<float> model(testing::device(), wide.model);
  const Hdf5File file((out / "flownets_0.h5").string(), Hdf5File::Mode::kRead);
  try {
    load_parameters(file, "", model.encoder().parameters(), false);
    FAIL();
  } catch (const Error& error) {
    EXPECT_NE(std::string(error.what()).find("wrong shape: /conv1.0.weight"), std::string::npos) << error.what();
  }
}

}  // namespace
}  // namespace magicvo
