// The trainer: exact resume, a save killed half-way, NaN stops, signals, the logs and plot of a
// run whose loss falls, pretrained FlowNetS weights converted from a PyTorch checkpoint.
#include <gtest/gtest.h>
#include <nlohmann/json.hpp>
#include <opencv2/imgcodecs.hpp>

#include <signal.h>
#include <fcntl.h>
#include <sys/wait.h>
#include <unistd.h>

#include <chrono>
#include <cstdlib>
#include <random>
#include <filesystem>
#include <fstream>
#include <sstream>
#include <thread>

#include "trainers/config.hpp"
#include "core/error.hpp"
#include "datasets/preprocess.hpp"
#include "datasets/synth.hpp"
#include "geometry/pose_geometry.hpp"
#include "optim/optimizer.hpp"
#include "trainers/evaluation.hpp"
#include "trainers/checkpoint.hpp"
#include "io/hdf5.hpp"
#include "io/state_io.hpp"
#include "trainers/run_logs.hpp"
#include "trainers/trainer.hpp"
#include "test_support.hpp"
#include "trainer_support.hpp"

namespace magicvo {
namespace {

namespace fs = std::filesystem;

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

// train.precision: double trains the model in double (its checkpoint holds values that float cannot
// represent) and the checkpoint loads into the float model eval and predict use, each value rounded
// to float once (within float's unit roundoff of itself).
TEST(Trainer, ADoubleRunsCheckpointLoadsIntoTheFloatModel) {
  MAGICVO_REQUIRE(testing::device().has_fp64(), "no cl_khr_fp64");
  const fs::path out = scratch("double-precision");
  const std::string config = config_with(out, "double", {{"train.precision", "double"}, {"train.validate", "false"}});
  train((out / "double").string(), 3, "", config);
  const auto stored = contents((out / "double/last.h5").string());
  const LoadedModel loaded = load_trained_model((out / "double/last.h5").string(), "");
  EXPECT_EQ(loaded.config.train.precision, Precision::kDouble);
  size_t compared = 0, beyond_float = 0;
  for (auto* p : loaded.model->parameters()) {
    const auto& want = stored.at("/model/" + p->name);
    const auto got = p->value.download();
    ASSERT_EQ(got.size(), want.size()) << p->name;
    for (size_t i = 0; i < got.size(); ++i) {
      EXPECT_LE(std::abs(double(got[i]) - want[i]), 6e-8 * std::abs(want[i])) << p->name << "[" << i << "]";
      beyond_float += double(float(want[i])) != want[i];
    }
    compared += got.size();
  }
  EXPECT_EQ(compared, 84122u);
  EXPECT_GT(beyond_float, compared / 2) << "the checkpoint holds float values: the run was not in double";
}

// The logs keep their loss columns in memory for the curve. A resumed run's logs keep the rows up
// to the checkpoint's step (train_log) and epoch (validation_log), in the files and in the curve,
// and continue from there: a row a killed run wrote after its checkpoint is not repeated.
TEST(RunLogs, AResumedRunKeepsTheRowsUpToItsCheckpointInTheFilesAndTheCurve) {
  const fs::path out = scratch("run-logs");
  {
    RunLogs logs(out.string(), true, nullptr);
    for (uint64_t step = 1; step <= 5; ++step) logs.add(StepRow{step, 1 + (step - 1) / 2, 10.0 / double(step)});
    logs.add(ValidationRow{1, 2, 4.5});
    logs.add(ValidationRow{2, 4, 2.5});
    logs.add(ValidationRow{3, 6, 1.5});  // (no step 6 was logged: a killed run's rows need not line up)
    EXPECT_EQ(logs.curves().train_losses.size(), 5u);
    EXPECT_EQ(logs.curves().validation_steps, (std::vector<double>{2, 4, 6}));
  }
  const RunLogs::Position checkpoint{3, 1};
  RunLogs resumed(out.string(), true, &checkpoint);
  EXPECT_EQ(resumed.curves().train_steps, (std::vector<double>{1, 2, 3}));
  EXPECT_EQ(resumed.curves().train_losses, (std::vector<double>{10, 5, std::stod(fmt::format("{:.6g}", 10.0 / 3))}));
  EXPECT_EQ(resumed.curves().validation_steps, (std::vector<double>{2}));
  EXPECT_EQ(resumed.curves().validation_losses, (std::vector<double>{4.5}));
  resumed.add(StepRow{4, 2, 2.0});
  EXPECT_EQ(resumed.curves().train_steps, (std::vector<double>{1, 2, 3, 4}));
  std::ifstream log(out / "train_log.csv");
  std::vector<std::string> lines;
  for (std::string line; std::getline(log, line);) lines.push_back(line);
  ASSERT_EQ(lines.size(), 5u);
  EXPECT_EQ(lines[0], "step,epoch,loss,grad_norm,pairs_per_second,seconds,learning_rate");
  EXPECT_EQ(lines[3].substr(0, 4), "3,2,");
  EXPECT_EQ(lines[4].substr(0, 6), "4,2,2,");
  std::ifstream validation(out / "validation_log.csv");
  size_t validation_lines = 0;
  for (std::string line; std::getline(validation, line);) ++validation_lines;
  EXPECT_EQ(validation_lines, 2u);
  // A rank that does not write (not the root) opens no file.
  const fs::path elsewhere = scratch("run-logs-other-rank");
  RunLogs other(elsewhere.string(), false, nullptr);
  other.add(StepRow{1, 1, 1.0});
  EXPECT_FALSE(fs::exists(elsewhere / "train_log.csv"));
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
  // validation_log.csv: header + epochs 1..4 (10 steps each). Validation sequence 01 is shorter
  // than 100 m, so the score is the validation loss, and best.h5 holds the step of the smallest.
  std::ifstream validation(out / "validation_log.csv");
  std::getline(validation, header);
  EXPECT_EQ(header, "epoch,step,loss,t_rel_percent,r_rel_deg_per_100m,ate_m");
  std::vector<std::pair<double, uint64_t>> scores;  // (loss, step) per epoch
  for (std::string line; std::getline(validation, line);) {
    double epoch, step, loss;
    ASSERT_EQ(std::sscanf(line.c_str(), "%lf,%lf,%lf", &epoch, &step, &loss), 3) << line;
    scores.push_back({loss, uint64_t(step)});
  }
  ASSERT_EQ(scores.size(), 4u);
  std::vector<uint64_t> improvements;  // the steps at which best.h5 was written
  double best = INFINITY;
  for (const auto& [loss, step] : scores)
    if (loss < best) best = loss, improvements.push_back(step);
  const TrainingState best_state = read_checkpoint_state((out / "best.h5").string());
  EXPECT_EQ(best_state.step, improvements.back());
  EXPECT_NEAR(best_state.best_score, best, 1e-5 * best);  // the log keeps 6 digits
  // The previous version of each checkpoint is kept and loads: last.h5 was written at steps 10,
  // 20, 30 and 40; best.h5 at each improvement.
  const Config config = load_config(kTinyConfig);
  MagicVO<float> model(testing::device(), config.model);
  EXPECT_EQ(load_checkpoint<float>((out / "last.prev.h5").string(), model, nullptr).step, 30u);
  if (improvements.size() >= 2)
    EXPECT_EQ(load_checkpoint<float>((out / "best.prev.h5").string(), model, nullptr).step,
              improvements[improvements.size() - 2]);
  else
    EXPECT_FALSE(fs::exists(out / "best.prev.h5"));
}

TEST(Trainer, AProcessKilledDuringASaveLeavesThePreviousCheckpointLoadable) {
  const fs::path out = scratch("killed");
  // Once a first last.h5 is complete, the process is frozen while a later write of last.h5 is under
  // way (its temporary file exists: stop_when checks it again once the process has stopped), then
  // killed there.
  const pid_t pid = spawn({"train", "--config", kTinyConfig, "--data", dataset(), "--out", out.string(), "--quiet"},
                          {}, (out / "output.txt").string());
  ASSERT_GT(pid, 0);
  const bool first = wait_for([&] { return fs::exists(out / "last.h5"); }, 120);
  ASSERT_TRUE(first) << read_file(out / "output.txt");
  const std::string temporary = ".last.h5.tmp-" + std::to_string(pid);
  const bool writing = stop_when(pid, [&] { return fs::exists(out / temporary); }, 120);
  ASSERT_TRUE(writing) << read_file(out / "output.txt");
  const uint64_t complete_step = read_checkpoint_state((out / "last.h5").string()).step;  // the save before
  kill(pid, SIGKILL);
  int status = 0;
  waitpid(pid, &status, 0);
  EXPECT_TRUE(WIFSIGNALED(status));
  EXPECT_TRUE(fs::exists(out / temporary)) << "the half-written file is left under its temporary name";
  const TrainingState state = read_checkpoint_state((out / "last.h5").string());
  EXPECT_EQ(state.step, complete_step);
  EXPECT_EQ(state.step % 10, 0u) << "an epoch-end checkpoint (10 steps an epoch), whole";
  EXPECT_GE(state.step, 10u);
  const Config config = load_config(kTinyConfig);
  MagicVO<float> model(testing::device(), config.model);
  EXPECT_NO_THROW(load_checkpoint<float>((out / "last.h5").string(), model, nullptr));
}

size_t line_count(const fs::path& path) {
  std::ifstream file(path);
  size_t lines = 0;
  for (std::string line; std::getline(file, line);) ++lines;
  return lines;
}

// "stopped by signal 15 after step 13: ..." -> 13, or -1 when the line is missing.
long reported_step(const std::string& output, const std::string& why) {
  const std::string prefix = "stopped by " + why + " after step ";
  const size_t at = output.find(prefix);
  return at == std::string::npos ? -1 : std::atol(output.c_str() + at + prefix.size());
}

// SIGINT and SIGTERM: the current step finishes, a checkpoint of exactly the step the run reports
// is written after the signal (not the one that existed before it), the log holds every step up
// to it, and the exit status is 0.
class StopSignal : public ::testing::TestWithParam<int> {};

TEST_P(StopSignal, FinishesTheStepWritesItsCheckpointAndExitsZero) {
  const int signal_number = GetParam();
  const fs::path out = scratch(fmt::format("signal{}", signal_number));
  const std::string config = config_with(out, "signal", {{"train.checkpoint_every", "1000"}});  // saves at epoch ends
  const pid_t pid = spawn({"train", "--config", config, "--data", dataset(), "--out", (out / "run").string(), "--quiet"},
                          {}, (out / "output.txt").string());
  // Past the first epoch's checkpoint (step 10), so an old last.h5 is there to be mistaken.
  ASSERT_TRUE(wait_for([&] { return line_count(out / "run" / "train_log.csv") >= 1 + 12; }, 120))
      << read_file(out / "output.txt");
  const auto sent = fs::file_time_type::clock::now();
  kill(pid, signal_number);
  int status = 0;
  waitpid(pid, &status, 0);
  const std::string output = read_file(out / "output.txt");
  ASSERT_TRUE(WIFEXITED(status)) << output;
  EXPECT_EQ(WEXITSTATUS(status), 0) << output;
  const long step = reported_step(output, fmt::format("signal {}", signal_number));
  ASSERT_GE(step, 12) << output;
  const fs::path last = out / "run" / "last.h5";
  EXPECT_NE(output.find(last.string()), std::string::npos) << output;
  EXPECT_EQ(read_checkpoint_state(last.string()).step, uint64_t(step)) << output;
  if (step % 10 != 0)  // not an epoch end, whose own save may have come first
    EXPECT_GE(fs::last_write_time(last), sent) << "the checkpoint predates the signal";
  EXPECT_EQ(line_count(out / "run" / "train_log.csv"), 1u + size_t(step));
}

INSTANTIATE_TEST_SUITE_P(Signals, StopSignal, ::testing::Values(SIGINT, SIGTERM),
                         [](const auto& info) { return info.param == SIGINT ? std::string("SIGINT") : std::string("SIGTERM"); });

TEST(Trainer, TheTimeBudgetStopsWithACheckpointOfTheLastStep) {
  const fs::path out = scratch("budget");
  const std::string config = config_with(out, "budget", {{"train.time_budget_minutes", "0.0001"}});  // 6 ms
  const TrainResult result = train((out / "run").string(), 0, "", config);
  EXPECT_TRUE(result.interrupted);
  EXPECT_EQ(result.steps, 1u) << "a step of the tiny model takes longer than 6 ms";
  EXPECT_EQ(read_checkpoint_state((out / "run" / "last.h5").string()).step, 1u);
}

// The loader without a background thread (data.prefetch: 0) gives the same run, bit for bit.
TEST(Trainer, PrefetchZeroGivesTheSameRun) {
  const fs::path out = scratch("prefetch");
  const std::string config = config_with(out, "noprefetch", {{"data.prefetch", "0"}});
  train((out / "default").string(), 6);
  train((out / "none").string(), 6, "", config);
  const auto a = contents((out / "default" / "last.h5").string()), b = contents((out / "none" / "last.h5").string());
  ASSERT_EQ(a.size(), b.size());
  for (const auto& [name, values] : a) EXPECT_EQ(values, b.at(name)) << name;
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
    file.close();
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
// A checkpoint of format 1 (until 0.4.0, the model's constants beside it in /normalization):
// tests/data/checkpoint_format1.h5, written by the build before the change (ba25276's `magicvo
// train`, 2 SGD steps of a micro model with model.standardize_pose on rendered 128x64 frames). It
// loads: its constants are the file's values to the bit; written again (format 2, the constants in
// /model) and loaded, the model is the same and predicts the same bits.
TEST(Checkpoint, AFormatOneCheckpointStillLoads) {
  const std::string v1 = std::string(MAGICVO_SOURCE_DIR) + "/tests/data/checkpoint_format1.h5";
  std::vector<double> mean, deviation, pose_mean, pose_std;
  {
    const Hdf5File file(v1, Hdf5File::Mode::kRead);
    ASSERT_EQ(file.read<int64_t>("/format_version"), std::vector<int64_t>{1});
    ASSERT_FALSE(file.exists("/model/input_mean"));
    mean = file.read<double>("/normalization/mean"), deviation = file.read<double>("/normalization/std");
    pose_mean = file.read<double>("/normalization/pose_mean"), pose_std = file.read<double>("/normalization/pose_std");
  }
  LoadedModel loaded = load_trained_model(v1, "");
  const std::vector<ModelConstant> constants = loaded.model->constants();
  ASSERT_EQ(constants.size(), 4u);
  EXPECT_EQ(constants[0].values, mean);
  EXPECT_EQ(constants[1].values, deviation);
  EXPECT_EQ(constants[2].values, pose_mean);
  EXPECT_EQ(constants[3].values, pose_std);
  EXPECT_NE(pose_std, std::vector<double>(6, 1.0)) << "the fixture's head is standardised";
  for (size_t c = 0; c < 3; ++c) {
    EXPECT_EQ(loaded.stats.mean[c], mean[c]);
    EXPECT_EQ(loaded.stats.std[c], deviation[c]);
  }

  const fs::path out = scratch("format1");
  const std::string v2 = (out / "again.h5").string();
  TrainingState state = read_checkpoint_state(v1);
  save_checkpoint<float>(v2, *loaded.model, nullptr, state);
  {
    const Hdf5File file(v2, Hdf5File::Mode::kRead);
    EXPECT_EQ(file.read<int64_t>("/format_version"), std::vector<int64_t>{kCheckpointVersion});
    EXPECT_EQ(file.read<double>("/model/input_std"), deviation);
    EXPECT_EQ(file.read<double>("/model/pose_mean"), pose_mean);
    EXPECT_FALSE(file.exists("/normalization/mean"));
  }
  LoadedModel again = load_trained_model(v2, "");
  for (const auto& s : loaded.model->state())  // every tensor as the old file holds it
    EXPECT_EQ(Hdf5File(v2, Hdf5File::Mode::kRead).read<double>("/model/" + s.name),
              Hdf5File(v1, Hdf5File::Mode::kRead).read<double>("/model/" + s.name))
        << s.name;
  const KittiSequence sequence = open_sequence(dataset(), "01", true);
  const FrameSize size{loaded.config.model.input_width, loaded.config.model.input_height};
  const auto first = predict_sequence(*loaded.model, sequence, size, loaded.stats, 3, 2);
  const auto second = predict_sequence(*again.model, sequence, size, again.stats, 3, 2);
  EXPECT_EQ(first.relatives, second.relatives);
}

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
  const auto stored_mean = file.read<double>("/model/pose_mean");
  const auto stored_std = file.read<double>("/model/pose_std");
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
  MAGICVO_REQUIRE(testing::run_command("/usr/bin/python3 -c 'import torch, h5py'", output) == 0,
                  "python3-torch or python3-h5py is not installed");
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
    if bn:  # kept as it is, for an encoder with batch norm
        with h5py.File("{0}/expected_2.h5", "w") as f:
            for key, value in sd.items():
                if key.startswith("conv") and not key.endswith("num_batches_tracked"):
                    f[key] = value.numpy()
)",
                                         out.string());
  std::ofstream(out / "make.py") << script;
  ASSERT_EQ(testing::run_command("/usr/bin/python3 " + (out / "make.py").string(), output), 0) << output;
  // 0: plain, 1: batch norm folded into the plain encoder, 2: batch norm kept, in an encoder with it.
  Config with_norm = config;
  with_norm.model.encoder.batch_norm = true;
  std::ofstream(out / "tiny_bn.yaml") << config_to_yaml(with_norm);
  for (int bn : {0, 1, 2}) {
    const std::string converted = (out / fmt::format("flownets_{}.h5", bn)).string();
    ASSERT_EQ(testing::run_command(fmt::format("/usr/bin/python3 {}/scripts/convert_flownet.py {}/flownets_{}.pth.tar {}{}",
                                               MAGICVO_SOURCE_DIR, out.string(), std::min(bn, 1), converted,
                                               bn == 2 ? " --keep-batch-norm" : ""),
                                   output),
              0)
        << output;
    // Train one step from it with the encoder frozen: the encoder keeps exactly the converted
    // weights (and, frozen, runs in evaluation mode: its running statistics stay).
    TrainOptions options;
    options.config = bn == 2 ? (out / "tiny_bn.yaml").string() : kTinyConfig;
    options.data = dataset();
    options.out = (out / fmt::format("run_{}", bn)).string();
    options.pretrained = converted;
    options.freeze_encoder = true;
    options.max_steps = 1;
    options.quiet = true;
    run_training(options);
    const Hdf5File checkpoint(options.out + "/last.h5", Hdf5File::Mode::kRead);
    const Hdf5File expected((out / fmt::format("expected_{}.h5", bn)).string(), Hdf5File::Mode::kRead);
    const std::vector<std::string> names =
        bn == 2 ? std::vector<std::string>{"conv1.0.weight", "conv1.1.weight", "conv1.1.bias", "conv3_1.1.running_mean",
                                           "conv6.1.running_var"}
                : std::vector<std::string>{"conv1.0.weight", "conv1.0.bias", "conv3_1.0.weight", "conv6.0.bias"};
    for (const std::string& name : names) {
      const auto got = checkpoint.read<double>("/model/" + name);
      const auto want = expected.read<double>("/" + name);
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
    load_state(file, "", model.encoder().state(), false);
    FAIL();
  } catch (const Error& error) {
    EXPECT_NE(std::string(error.what()).find("wrong shape: /conv1.0.weight"), std::string::npos) << error.what();
  }
}



// Resume refuses a configuration that makes another run, naming each key with both values;
// allowed changes are printed; --allow-config-change takes the rest.
TEST(Resume, ComparesTheConfigurationWithTheCheckpoints) {
  const fs::path out = scratch("config-change");
  const std::string run = (out / "run").string();
  train(run, 2);
  const std::string last = run + "/last.h5";
  const std::string other_batch = config_with(out, "batch3", {{"data.batch", "3"}, {"model.seed", "8"}});
  int status = 0;
  std::string output = cli(fmt::format("train --config {} --data {} --out {} --resume {} --max-steps 1 --quiet",
                                       other_batch, dataset(), run, last), &status);
  EXPECT_NE(status, 0) << output;
  EXPECT_NE(output.find("differs from the checkpoint's in keys that make it another run"), std::string::npos) << output;
  EXPECT_NE(output.find("data.batch: 2 -> 3"), std::string::npos) << output;
  EXPECT_NE(output.find("model.seed: 7 -> 8"), std::string::npos) << output;
  EXPECT_EQ(read_checkpoint_state(last).step, 2u) << "nothing was trained";

  const std::string faster = config_with(out, "lr", {{"optimizer.learning_rate", "0.02"}});
  output = cli(fmt::format("train --config {} --data {} --out {} --resume {} --max-steps 1 --quiet", faster, dataset(),
                           run, last), &status);
  EXPECT_EQ(status, 0) << output;
  EXPECT_NE(output.find("with a changed configuration:\n"), std::string::npos) << output;
  EXPECT_NE(output.find("\n  optimizer.learning_rate: 0.01 -> 0.02"), std::string::npos) << output;
  EXPECT_EQ(output.find("data.root"), std::string::npos) << "the same --data is no change:\n" << output;
  EXPECT_EQ(read_checkpoint_state(last).step, 3u);

  output = cli(fmt::format("train --config {} --data {} --out {} --resume {} --max-steps 1 --quiet --allow-config-change",
                           other_batch, dataset(), run, last), &status);
  EXPECT_EQ(status, 0) << output;
  EXPECT_NE(output.find("accepted by --allow-config-change:"), std::string::npos) << output;
  EXPECT_NE(output.find("data.batch: 2 -> 3"), std::string::npos) << output;
}

TEST(Trainer, AnUnwritableOutputFolderIsRefusedBeforeAnyStep) {
  const fs::path out = scratch("unwritable");
  std::ofstream(out / "a_file") << "not a folder";
  int status = 0;
  const std::string output = cli(fmt::format("train --config {} --data {} --out {} --quiet", kTinyConfig, dataset(),
                                             (out / "a_file" / "run").string()), &status);
  EXPECT_NE(status, 0) << output;
  EXPECT_NE(output.find("output folder " + (out / "a_file" / "run").string() + ": cannot create it"), std::string::npos)
      << output;
  EXPECT_EQ(output.find("training "), std::string::npos) << "the run started:\n" << output;
}

// Mounts a tmpfs of `kilobytes` at `folder` (root only, as CI runs); false when it cannot.
bool mount_small_filesystem(const fs::path& folder, size_t kilobytes, std::string& output) {
  fs::create_directories(folder);
  return ::geteuid() == 0 &&
         testing::run_command(fmt::format("mount -t tmpfs -o size={}k tmpfs {}", kilobytes, folder.string()), output) == 0;
}

// The disk fills up during a run (the test freezes the process once its first checkpoint, at step
// 3, is written, and fills a small tmpfs): the next save fails, before or during its write, and the
// run exits 1 with the error, leaving no temporary file and the step-3 checkpoint whole. Before
// the checked output path, a write that failed half-way left HDF5 a handle it could not close and
// the process died with SIGSEGV in HDF5's exit handler, the temporary file left behind. (A failure
// in the middle of the write itself is Outputs.ACheckpointThatCannotBeWrittenKeepsThePreviousOneWhole's.)
TEST(Checkpoint, ADiskThatFillsUpDuringARunLeavesAWholeCheckpointAndAClearError) {
  const fs::path out = scratch("fills-up");
  const fs::path small = out / "small";
  std::string mount_output;
  MAGICVO_REQUIRE(mount_small_filesystem(small, 3000, mount_output), "cannot mount a small tmpfs (needs root): " + mount_output);
  const std::string config = config_with(out, "often", {{"train.checkpoint_every", "3"}});
  const fs::path run = small / "run";
  const pid_t pid = spawn({"train", "--config", config, "--data", dataset(), "--out", run.string(), "--quiet"}, {},
                          (out / "output.txt").string());
  bool filled = false;
  if (stop_when(pid, [&] { return fs::exists(run / "last.h5"); }, 120)) {
    {
      std::ofstream filler(small / "filler", std::ios::binary);  // until the file system is full
      const std::string block(4096, 'x');
      while (filler.write(block.data(), block.size())) {
      }
    }
    filled = true;
    kill(pid, SIGCONT);
  }
  int status = 0;
  waitpid(pid, &status, 0);
  const std::string output = read_file(out / "output.txt");
  std::vector<std::string> left;
  for (const auto& entry : fs::directory_iterator(run)) left.push_back(entry.path().filename().string());
  uint64_t saved_step = 0;
  std::string load_error;
  if (fs::exists(run / "last.h5")) {
    saved_step = read_checkpoint_state((run / "last.h5").string()).step;
    MagicVO<float> model(testing::device(), load_config(kTinyConfig).model);
    load_error = testing::error_of([&] { load_checkpoint<float>((run / "last.h5").string(), model, nullptr); });
  }
  std::string ignored;
  testing::run_command("umount " + small.string(), ignored);
  ASSERT_TRUE(filled) << output;
  ASSERT_TRUE(WIFEXITED(status)) << "ended by signal " << (WIFSIGNALED(status) ? WTERMSIG(status) : 0) << "\n" << output;
  EXPECT_EQ(WEXITSTATUS(status), 1) << output;
  // Whichever write meets the full disk first, the next checkpoint or a log row, is named.
  const bool checkpoint_named = output.find("checkpoint " + (run / "last.h5").string() + ": not written") != std::string::npos;
  const bool log_named = output.find("log " + run.string()) != std::string::npos;
  EXPECT_TRUE(checkpoint_named || log_named) << output;
  EXPECT_TRUE(output.find("No space left on device") != std::string::npos ||  // the write failed
              output.find("MiB free on the file system") != std::string::npos)  // or was refused first
      << output;
  for (const auto& name : left) EXPECT_EQ(name.find(".tmp-"), std::string::npos) << name;
  EXPECT_EQ(saved_step, 3u) << "the checkpoint written before the disk filled up";
  EXPECT_EQ(load_error, "");
}

TEST(Checkpoint, AFullFileSystemIsAClearErrorNotACrash) {
  const fs::path out = scratch("full-disk");
  const fs::path small = out / "small";
  std::string mount_output;
  MAGICVO_REQUIRE(mount_small_filesystem(small, 200, mount_output), "cannot mount a small tmpfs (needs root): " + mount_output);
  int status = 0;
  const std::string output = cli(fmt::format("train --config {} --data {} --out {} --max-steps 3 --quiet", kTinyConfig,
                                             dataset(), (small / "run").string()), &status);
  std::vector<std::string> left;
  for (const auto& entry : fs::directory_iterator(small / "run")) left.push_back(entry.path().filename().string());
  std::string ignored;
  testing::run_command("umount " + small.string(), ignored);
  EXPECT_EQ(status, 1) << output;  // an error, not a signal (-1)
  EXPECT_NE(output.find("not written: 0.2 MiB free on the file system of"), std::string::npos) << output;
  for (const auto& name : left) EXPECT_EQ(name.find(".tmp-"), std::string::npos) << name;
}

// Every command that loads a checkpoint or pretrained weights refuses a non-finite tensor, naming
// the file and the dataset (eval and predict used to print nan; resume reported it steps later).
TEST(Checkpoint, NonFiniteTensorsAreRefusedByEveryCommand) {
  const fs::path out = scratch("nan-load");
  train((out / "run").string(), 2);
  const Config config = load_config(kTinyConfig);
  MagicVO<float> model(testing::device(), config.model);
  OptimizerConfig optimizer_config = config.optimizer;
  optimizer_config.schedule_steps = 100;
  auto optimizer = make_optimizer<float>(optimizer_config, model.parameters());
  load_checkpoint<float>((out / "run" / "last.h5").string(), model, optimizer.get());
  TrainingState state = read_checkpoint_state((out / "run" / "last.h5").string());
  for (auto* p : model.parameters())
    if (p->name == "fc.2.bias") {
      auto values = p->value.download();
      values[3] = NAN;
      p->value.upload(values);
    }
  const std::string poisoned = (out / "nan.h5").string();
  save_checkpoint<float>(poisoned, model, optimizer.get(), state);
  const std::string sequence = (fs::path(dataset()) / "sequences" / "01").string();
  const std::vector<std::string> commands = {
      fmt::format("eval --checkpoint {} --data {} --sequences 01 --out {}", poisoned, dataset(), (out / "eval").string()),
      fmt::format("predict --checkpoint {} --sequence {} --out {}", poisoned, sequence, (out / "p.txt").string()),
      fmt::format("train --config {} --data {} --out {} --resume {} --quiet", kTinyConfig, dataset(),
                  (out / "run").string(), poisoned)};
  for (const auto& command : commands) {
    int status = 0;
    const std::string output = cli(command, &status);
    EXPECT_NE(status, 0) << command << "\n" << output;
    EXPECT_NE(output.find(poisoned + ": dataset '/model/fc.2.bias' holds a non-finite value (nan at element 3"),
              std::string::npos)
        << command << "\n" << output;
  }
  // Input statistics too.
  for (auto* p : model.parameters())
    if (p->name == "fc.2.bias") p->value.fill(0.0f);
  // The model refuses such a constant, so the file is written by hand: what read_checkpoint_state
  // reads before the model's constants, and a deviation that is not a number.
  const std::string bad_stats = (out / "bad_stats.h5").string();
  {
    Hdf5File file(bad_stats, Hdf5File::Mode::kCreate);
    file.write<int64_t>("/format_version", {1}, {kCheckpointVersion});
    for (const char* counter : {"/rng/seed", "/rng/offset", "/loader/epoch", "/loader/window", "/train/epoch", "/train/step"})
      file.write<uint64_t>(counter, {1}, {1});
    file.write<double>("/train/best_score", {1}, {1.0});
    file.write<double>("/model/input_mean", {3}, {0.4, 0.5, 0.6});
    file.write<double>("/model/input_std", {3}, {0.2, NAN, 0.2});
    file.write_string("/config", state.config_text);
    file.close();
  }
  int status = 0;
  std::string output = cli(fmt::format("predict --checkpoint {} --sequence {} --out {}", bad_stats, sequence,
                                       (out / "p.txt").string()), &status);
  EXPECT_NE(status, 0) << output;
  EXPECT_NE(output.find(bad_stats + ": /model/input_mean, /model/input_std of channel 1 are 0.5 and nan"),
            std::string::npos)
      << output;
  // A pretrained encoder with an infinity.
  {
    Hdf5File file((out / "encoder.h5").string(), Hdf5File::Mode::kCreate);
    auto encoder = model.encoder().parameters();
    auto values = encoder[0]->value.download();
    values[0] = INFINITY;
    encoder[0]->value.upload(values);
    save_state(file, "", model.encoder().state());
    file.close();
  }
  output = cli(fmt::format("train --config {} --data {} --out {} --pretrained {} --quiet", kTinyConfig, dataset(),
                           (out / "pretrained").string(), (out / "encoder.h5").string()), &status);
  EXPECT_NE(status, 0) << output;
  EXPECT_NE(output.find((out / "encoder.h5").string() + ": dataset '/conv1.0.weight' holds a non-finite value (inf"),
            std::string::npos)
      << output;
}

// A model larger than the device is refused before its allocation, naming the sizes (PoCL used to
// abort the process on `p->mem_ptr != NULL`). 2 layers of a 12,000-wide Bi-LSTM: 4.6 billion
// parameters, 37 GB of values and gradients.
TEST(Trainer, AModelLargerThanTheDeviceIsRefusedBeforeItsAllocation) {
  const fs::path out = scratch("huge");
  const std::string config = config_with(out, "huge", {{"model.lstm_hidden", "12000"}});
  int status = 0;
  const std::string output =
      cli(fmt::format("train --config {} --data {} --out {} --quiet", config, dataset(), (out / "run").string()), &status);
  EXPECT_EQ(status, 1) << output;
  EXPECT_NE(output.find("the model's LSTM and head ("), std::string::npos) << output;
  EXPECT_NE(output.find("MiB of device memory"), std::string::npos) << output;
}

// Prediction against forward passes made here, window by window, with the documented rule:
// windows of `window` pairs back to back, the last one aligned to the sequence's end, a pair in
// two windows keeping its first prediction. `magicvo predict` and `magicvo eval` write the same
// trajectory, composed from the ground truth's first pose.
TEST(Evaluation, PredictAndEvalMatchManualPerWindowForwardPasses) {
  const fs::path out = scratch("predict");
  train((out / "run").string(), 3);
  const std::string checkpoint = (out / "run" / "last.h5").string();
  const Config config = load_config(kTinyConfig);
  MagicVO<float> model(testing::device(), config.model);
  load_checkpoint<float>(checkpoint, model, nullptr);
  NormalizationStats stats;
  stats.mean = model.input_mean(), stats.std = model.input_std();
  const KittiSequence sequence = open_sequence(dataset(), "01", true);
  const size_t pairs = sequence.frames() - 1, window = 5;  // 39 pairs: 7 windows and one more at the end
  const FrameSize size{config.model.input_width, config.model.input_height};
  std::vector<PoseVector> manual(pairs);
  std::vector<bool> done(pairs, false);
  std::vector<size_t> starts;
  for (size_t start = 0; start + window <= pairs; start += window) starts.push_back(start);
  if (starts.back() + window < pairs) starts.push_back(pairs - window);
  ASSERT_EQ(starts.size(), 8u);
  ASSERT_EQ(starts.back(), 34u);
  for (size_t start : starts) {
    std::vector<float> frames;
    for (size_t f = start; f <= start + window; ++f) {
      auto frame = load_frame(sequence.images[f], size);
      normalize_frame(frame, stats);
      frames.insert(frames.end(), frame.begin(), frame.end());
    }
    const auto input = Tensor<float>::from_host(testing::device(), {1, window + 1, 3, size.height, size.width}, frames);
    const auto poses = model.forward(input, Pass::evaluation()).download();
    for (size_t t = 0; t < window; ++t) {
      if (done[start + t]) continue;
      for (size_t k = 0; k < 6; ++k) manual[start + t][k] = poses[t * 6 + k];
      done[start + t] = true;
    }
  }
  const SequencePrediction predicted = predict_sequence(model, sequence, size, stats, window, config.data.batch);
  for (size_t p = 0; p < pairs; ++p)
    for (size_t k = 0; k < 6; ++k) EXPECT_NEAR(predicted.relatives[p][k], manual[p][k], 1e-6) << p << " " << k;
  const auto expected = compose_trajectory(manual, sequence.poses->front());
  int status = 0;
  std::string output = cli(fmt::format("predict --checkpoint {} --sequence {}/sequences/01 --out {} --window 5",
                                       checkpoint, dataset(), (out / "01.txt").string()), &status);
  ASSERT_EQ(status, 0) << output;
  output = cli(fmt::format("eval --checkpoint {} --data {} --sequences 01 --window 5 --out {}", checkpoint, dataset(),
                           (out / "eval").string()), &status);
  ASSERT_EQ(status, 0) << output;
  EXPECT_NE(output.find("n/a"), std::string::npos) << "sequence 01 is shorter than 100 m:\n" << output;
  EXPECT_EQ(output.find(" 0.00 "), std::string::npos) << output;
  for (const fs::path written : {out / "01.txt", out / "eval" / "01.txt"}) {
    const auto poses = read_poses_file(written.string(), sequence.frames());
    for (size_t f = 0; f < poses.size(); ++f)
      EXPECT_LT((poses[f] - expected[f]).cwiseAbs().maxCoeff(), 1e-5) << written << " frame " << f;
  }
  // The rule's window count and its refusal of a negative window.
  output = cli(fmt::format("predict --checkpoint {} --sequence {}/sequences/01 --out {} --window -5", checkpoint,
                           dataset(), (out / "x.txt").string()), &status);
  EXPECT_NE(status, 0) << output;
  EXPECT_NE(output.find("--window"), std::string::npos) << output;
}

// eval --align scores each trajectory as `magicvo metrics --align` scores the file eval wrote, and
// reports the mean of the sequences beside the devkit's.
TEST(Evaluation, AlignedScoresAreThoseOfMetricsOnTheWrittenTrajectories) {
  const fs::path out = scratch("eval-aligned");
  train((out / "run").string(), 2);
  int status = 0;
  const std::string table = cli(fmt::format("eval --checkpoint {} --data {} --sequences 00,01 --align 7dof --out {}",
                                            (out / "run" / "last.h5").string(), dataset(), (out / "eval").string()),
                                &status);
  ASSERT_EQ(status, 0) << table;
  EXPECT_NE(table.find("mean/seq"), std::string::npos) << table;
  EXPECT_NE(table.find("aligned to its ground truth first: 7dof"), std::string::npos) << table;
  std::ifstream in(out / "eval" / "results.json");
  const auto results = nlohmann::json::parse(std::string(std::istreambuf_iterator<char>(in), {}));
  EXPECT_EQ(results["alignment"], "7dof");
  double ate_sum = 0;
  for (size_t i = 0; i < 2; ++i) {
    const auto& scored = results["sequences"][i];
    const std::string id = scored["sequence"];
    std::string output;
    ASSERT_EQ(testing::run_command(fmt::format("{} metrics --gt {}/poses/{}.txt --est {}/{}.txt --align 7dof --json",
                                               MAGICVO_CLI_PATH, dataset(), id, (out / "eval").string(), id),
                                   output),
              0)
        << output;
    const auto metrics = nlohmann::json::parse(output);
    // The file holds 10 significant digits (write_poses_file's {:.9e}); a relative 1e-6 is far above them.
    for (const char* key : {"ate_m", "scale", "frame_t_error_m", "frame_r_error_deg"})
      EXPECT_NEAR(scored["model"][key].get<double>(), metrics[key].get<double>(),
                  1e-6 * std::max(1.0, std::abs(metrics[key].get<double>())))
          << id << " " << key;
    EXPECT_NE(scored["model"]["scale"].get<double>(), 1.0) << id;
    ate_sum += metrics["ate_m"].get<double>();
  }
  EXPECT_NEAR(results["mean_of_sequences"]["model"]["ate_m"].get<double>(), ate_sum / 2, 1e-6);
}

// train --seeds runs one run per seed into <out>/seed_<N>, each the run its model.seed makes; eval
// of their checkpoints summarises them as mean and sample standard deviation beside each figure.
TEST(Evaluation, SeedsTrainIntoTheirFoldersAndEvalSummarisesThem) {
  const fs::path out = scratch("seeds");
  int status = 0;
  std::string output = cli(fmt::format("train --config {} --data {} --out {} --seeds 3,4 --max-steps 2 --quiet",
                                       kTinyConfig, dataset(), (out / "runs").string()), &status);
  ASSERT_EQ(status, 0) << output;
  EXPECT_NE(output.find("eval --checkpoint"), std::string::npos) << output;
  const std::string seed_3 = (out / "runs" / "seed_3" / "last.h5").string(),
                    seed_4 = (out / "runs" / "seed_4" / "last.h5").string();
  // Seed 3's run is the run of a config that says model.seed: 3.
  const TrainResult alone = train((out / "alone").string(), 2, "", config_with(out, "seed3", {{"model.seed", "3"}}));
  const auto by_config = contents(alone.last_checkpoint), by_seeds = contents(seed_3), other = contents(seed_4);
  EXPECT_EQ(by_seeds.at("/model/fc.0.weight"), by_config.at("/model/fc.0.weight"));
  EXPECT_NE(other.at("/model/fc.0.weight"), by_config.at("/model/fc.0.weight"));

  const std::string summary = (out / "summary.json").string();
  output = cli(fmt::format("eval --checkpoint {} --checkpoint {} --data {} --sequences 00,01 --summary {}", seed_3, seed_4,
                           dataset(), summary), &status);
  ASSERT_EQ(status, 0) << output;
  if (const size_t at = output.find("MagicVO over"); at != std::string::npos) std::printf("%s", output.substr(at).c_str());
  EXPECT_NE(output.find("over 2 checkpoints (seed_3, seed_4)"), std::string::npos) << output;
  std::ifstream in(summary);
  const auto json = nlohmann::json::parse(std::string(std::istreambuf_iterator<char>(in), {}));
  ASSERT_EQ(json["rows"].size(), 4u) << json.dump();  // 00, 01, mean, mean/seq
  std::vector<nlohmann::json> results;
  for (const char* seed : {"seed_3", "seed_4"}) {
    std::ifstream file(out / "runs" / seed / "eval" / "results.json");
    results.push_back(nlohmann::json::parse(std::string(std::istreambuf_iterator<char>(file), {})));
  }
  for (size_t row = 0; row < 2; ++row) {
    const auto& ate = json["rows"][row]["ate_m"];
    const double a = results[0]["sequences"][row]["model"]["ate_m"], b = results[1]["sequences"][row]["model"]["ate_m"];
    EXPECT_EQ(ate["each"][0].get<double>(), a);
    EXPECT_EQ(ate["each"][1].get<double>(), b);
    EXPECT_NEAR(ate["mean"].get<double>(), (a + b) / 2, 1e-12);
    EXPECT_NEAR(ate["std"].get<double>(), std::abs(a - b) / std::sqrt(2.0), 1e-12);  // sample deviation of two
    EXPECT_TRUE(json["rows"][row]["t_rel_percent"]["mean"].is_null());  // shorter than 100 m
  }
  EXPECT_EQ(json["rows"][2]["sequence"], "mean");
  EXPECT_EQ(json["rows"][2]["ate_m"]["each"][0].get<double>(), results[0]["mean"]["model"]["ate_m"].get<double>());
  EXPECT_EQ(json["rows"][3]["ate_m"]["each"][1].get<double>(),
            results[1]["mean_of_sequences"]["model"]["ate_m"].get<double>());

  // Two checkpoints of one run would be written into one folder; --seeds does not resume.
  output = cli(fmt::format("eval --checkpoint {} --checkpoint {} --data {} --sequences 01", seed_3, seed_3, dataset()),
               &status);
  EXPECT_NE(status, 0) << output;
  EXPECT_NE(output.find("would both be written to"), std::string::npos) << output;
  output = cli(fmt::format("train --config {} --data {} --out {} --seeds 1,2 --resume {}", kTinyConfig, dataset(),
                           (out / "again").string(), seed_3), &status);
  EXPECT_NE(status, 0) << output;
  EXPECT_NE(output.find("--seeds with --resume"), std::string::npos) << output;
  output = cli(fmt::format("train --config {} --data {} --out {} --seeds 1,x", kTinyConfig, dataset(),
                           (out / "again").string()), &status);
  EXPECT_NE(output.find("'x' is not a seed"), std::string::npos) << output;
}

// The mean-motion baseline comes from the checkpoint (the training split's motion, stored by the
// trainer), so eval needs only the sequences it evaluates; a checkpoint written before that still
// evaluates where its training sequences are, and elsewhere says what it needs.
TEST(Evaluation, NeedsOnlyTheSequencesItEvaluates) {
  const fs::path out = scratch("eval-alone");
  train((out / "run").string(), 2);
  const std::string checkpoint = (out / "run" / "last.h5").string();
  const TrainingState state = read_checkpoint_state(checkpoint);
  ASSERT_TRUE(state.motion_mean && state.motion_std);
  const auto motions = relative_vectors(*open_sequence(dataset(), "00", true).poses);
  for (size_t k = 0; k < 6; ++k) {
    double sum = 0;
    for (const auto& v : motions) sum += v[k];
    EXPECT_NEAR((*state.motion_mean)[k], sum / double(motions.size()), 1e-12) << "component " << k;
  }
  const fs::path alone = out / "alone";  // sequence 01 only
  fs::create_directories(alone / "sequences");
  fs::create_directories(alone / "poses");
  fs::copy(fs::path(dataset()) / "sequences" / "01", alone / "sequences" / "01", fs::copy_options::recursive);
  fs::copy_file(fs::path(dataset()) / "poses" / "01.txt", alone / "poses" / "01.txt");
  auto eval = [&](const std::string& ckpt, const fs::path& data, const std::string& name, int* status) {
    cli(fmt::format("eval --checkpoint {} --data {} --sequences 01 --out {}", ckpt, data.string(), (out / name).string()),
        status);
    std::ifstream in(out / name / "results.json");
    return std::string(std::istreambuf_iterator<char>(in), {});
  };
  int status = 0;
  const std::string beside_training = eval(checkpoint, dataset(), "with-00", &status);
  ASSERT_EQ(status, 0);
  const std::string on_its_own = eval(checkpoint, alone, "alone", &status);
  ASSERT_EQ(status, 0);
  EXPECT_EQ(on_its_own, beside_training);
  const auto results = nlohmann::json::parse(on_its_own);
  EXPECT_NE(results["mean"]["mean_motion"]["ate_m"], results["mean"]["zero_motion"]["ate_m"]);

  // The same checkpoint as an older version wrote it: without /motion.
  std::string output;
  MAGICVO_REQUIRE(testing::run_command("/usr/bin/python3 -c 'import h5py'", output) == 0, "needs h5py");
  const std::string old = (out / "old.h5").string();
  fs::copy_file(checkpoint, old);
  ASSERT_EQ(testing::run_command(fmt::format("/usr/bin/python3 -c \"import h5py; f = h5py.File('{}', 'a'); del f['motion']\"",
                                             old), output), 0) << output;
  EXPECT_FALSE(read_checkpoint_state(old).motion_mean);
  EXPECT_EQ(eval(old, dataset(), "old-with-00", &status), beside_training);
  EXPECT_EQ(status, 0);
  output = cli(fmt::format("eval --checkpoint {} --data {} --sequences 01 --out {}", old, alone.string(),
                           (out / "old-alone").string()), &status);
  EXPECT_NE(status, 0);
  EXPECT_NE(output.find("before checkpoints kept the training split's motion (/motion/mean)"), std::string::npos) << output;
  EXPECT_NE(output.find("its training sequences (00) in " + alone.string()), std::string::npos) << output;
}

// kill -9 at 12 seeded random moments of a run that saves every 2 steps (saves, validations and
// epoch ends among them): each time, what is on disk resumes, the progress lost is at most
// checkpoint_every steps, and the resumed run ends bit for bit where an uninterrupted run ends.
// $MAGICVO_RANDOM_KILLS sets another count: scripts/asan.sh takes the first 5 of the same moments
// (it looks for memory errors in the save and resume paths; 20 runs at its speed took 179 s). The
// default was 20 until 2026-12-22; 12 keeps CI within its time.
TEST(Resume, RandomKillsAllResumeToTheSameRun) {
  const fs::path out = scratch("kills");
  const std::string config = config_with(out, "kills", {{"train.checkpoint_every", "2"}});
  const size_t total = 16;
  // The uninterrupted run, timed from its first logged step to its end: the kills fall in that span.
  const fs::path straight = out / "straight";
  const pid_t straight_pid = spawn({"train", "--config", config, "--data", dataset(), "--out", straight.string(),
                                    "--max-steps", std::to_string(total), "--quiet"},
                                   {}, (out / "straight.txt").string());
  ASSERT_TRUE(wait_for([&] { return line_count(straight / "train_log.csv") >= 2; }, 120)) << read_file(out / "straight.txt");
  const auto first_step = std::chrono::steady_clock::now();
  int status = 0;
  waitpid(straight_pid, &status, 0);
  ASSERT_TRUE(WIFEXITED(status) && WEXITSTATUS(status) == 0) << read_file(out / "straight.txt");
  const double seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - first_step).count();
  const auto reference = contents((straight / "last.h5").string());
  std::mt19937 random(20261214);
  std::uniform_real_distribution<double> moment(0.0, seconds);
  std::string output;
  size_t largest_loss = 0, resumed_from_checkpoint = 0;
  const char* kills_set = std::getenv("MAGICVO_RANDOM_KILLS");
  const int kills = kills_set ? std::stoi(kills_set) : 12;
  ASSERT_GT(kills, 0) << "MAGICVO_RANDOM_KILLS=" << kills_set;
  for (int kill_number = 0; kill_number < kills; ++kill_number) {
    const fs::path run = out / fmt::format("run{}", kill_number);
    const double delay = moment(random);
    const pid_t pid = spawn({"train", "--config", config, "--data", dataset(), "--out", run.string(), "--max-steps",
                             std::to_string(total), "--quiet"},
                            {}, (out / "killed.txt").string());
    ASSERT_TRUE(wait_for([&] { return line_count(run / "train_log.csv") >= 2; }, 120)) << read_file(out / "killed.txt");
    std::this_thread::sleep_for(std::chrono::duration<double>(delay));
    kill(pid, SIGKILL);
    int wait_status = 0;
    waitpid(pid, &wait_status, 0);
    const size_t lines = fs::exists(run / "train_log.csv") ? line_count(run / "train_log.csv") : 0;
    const size_t finished = lines > 0 ? lines - 1 : 0;  // after the header
    uint64_t saved = 0;
    std::string resume;
    if (fs::exists(run / "last.h5")) {
      saved = read_checkpoint_state((run / "last.h5").string()).step;
      resume = " --resume " + (run / "last.h5").string();
      ++resumed_from_checkpoint;
    }
    if (finished > saved) largest_loss = std::max(largest_loss, size_t(finished - saved));
    EXPECT_LE(finished, saved + 2) << "kill " << kill_number << " at " << delay << " s: " << finished
                                   << " steps done, checkpoint at " << saved;
    if (saved < total) {  // (--max-steps 0 would mean no limit: a run that finished before the kill is compared as is)
      output = cli(fmt::format("train --config {} --data {} --out {} --max-steps {} --quiet{}", config, dataset(),
                               run.string(), total - saved, resume), &status);
      ASSERT_EQ(status, 0) << "kill " << kill_number << " at " << delay << " s:\n" << output;
    }
    const auto resumed = contents((run / "last.h5").string());
    ASSERT_EQ(resumed.size(), reference.size());
    for (const auto& [name, values] : reference)
      EXPECT_EQ(values, resumed.at(name)) << "kill " << kill_number << " at " << delay << " s: " << name;
    EXPECT_EQ(line_count(run / "train_log.csv"), 1 + total) << "the log holds each step once";
    fs::remove_all(run);
  }
  std::printf("%d kills within %.2f s of training after the first step: %zu resumed from a checkpoint, the others "
              "restarted; largest loss of progress %zu steps (checkpoint_every 2)\n",
              kills, seconds, resumed_from_checkpoint, largest_loss);
}


// Bad input on the command line, each named: a sequence number too large to be one, a negative
// step limit, a sequence id that is a path, a frame of another size in a sequence to predict,
// and a trajectory too short for KITTI's segments (n/a, not 0.00 %).
TEST(CommandLine, BadInputIsNamed) {
  const fs::path out = scratch("bad-input");
  train((out / "run").string(), 1);
  const std::string checkpoint = (out / "run" / "last.h5").string();
  int status = 0;
  std::string output = cli(fmt::format("eval --checkpoint {} --data {} --sequences 99999999999", checkpoint, dataset()),
                           &status);
  EXPECT_NE(status, 0) << output;
  EXPECT_NE(output.find("'99999999999' is not a sequence number"), std::string::npos) << output;
  output = cli(fmt::format("train --config {} --data {} --out {} --max-steps -1", kTinyConfig, dataset(),
                           (out / "neg").string()), &status);
  EXPECT_NE(status, 0) << output;
  EXPECT_NE(output.find("--max-steps"), std::string::npos) << output;
  output = cli(fmt::format("synth --out {} --sequence ../../escaped --frames 3 --width 32 --height 16",
                           (out / "synth").string()), &status);
  EXPECT_NE(status, 0) << output;
  EXPECT_NE(output.find("sequence id '../../escaped' is not a plain name"), std::string::npos) << output;
  EXPECT_FALSE(fs::exists(out / "escaped"));
  // A sequence whose frame 5 has another size: predict refuses it, as data check does.
  fs::copy(dataset(), out / "odd", fs::copy_options::recursive);
  for (const auto& entry : fs::directory_iterator(out / "odd"))
    if (entry.path().filename().string().rfind("magicvo_", 0) == 0) fs::remove(entry.path());
  cv::imwrite((out / "odd" / "sequences" / "01" / "image_2" / "000005.png").string(),
              cv::Mat(63, 127, CV_8UC3, cv::Scalar(9, 9, 9)));
  output = cli(fmt::format("predict --checkpoint {} --sequence {} --out {}", checkpoint,
                           (out / "odd" / "sequences" / "01").string(), (out / "odd.txt").string()), &status);
  EXPECT_NE(status, 0) << output;
  EXPECT_NE(output.find("000005.png: image is 127x63"), std::string::npos) << output;
  // 40 m of ground truth: no 100 m segment.
  std::vector<Pose> poses;
  for (int i = 0; i < 41; ++i) {
    Pose p = Pose::Identity();
    p(2, 3) = i;
    poses.push_back(p);
  }
  write_poses_file((out / "short.txt").string(), poses);
  output = cli(fmt::format("metrics --gt {} --est {}", (out / "short.txt").string(), (out / "short.txt").string()),
               &status);
  EXPECT_EQ(status, 0) << output;
  EXPECT_NE(output.find("t_rel n/a %   r_rel n/a deg/100 m"), std::string::npos) << output;
  output = cli(fmt::format("metrics --gt {} --est {} --json", (out / "short.txt").string(), (out / "short.txt").string()),
               &status);
  EXPECT_NE(output.find("\"t_rel_percent\":null"), std::string::npos) << output;
}

}  // namespace
}  // namespace magicvo
