// Data-parallel training over MPI, run as a user runs it: `mpirun -np N magicvo train` on
// loopback (--oversubscribe: the ranks share this machine's cores). N ranks must train the same
// model as one process with the same global batch, every run must repeat bit for bit, a run must
// resume on another number of ranks, and a rank that dies, hangs or gets a signal must stop the
// others with a named reason and a loadable checkpoint.
#include <gtest/gtest.h>

#include <signal.h>

#include <cmath>
#include <cstdlib>
#include <regex>

#include "trainers/config.hpp"
#include "dist/communicator.hpp"
#include "runtime/device.hpp"
#include "trainers/checkpoint.hpp"
#include "model/magicvo.hpp"
#include "test_support.hpp"
#include "trainer_support.hpp"

namespace magicvo {
namespace {

// Open MPI refuses root unless told; CI runs as root.
std::vector<std::string> mpi_environment() {
  return {"OMPI_ALLOW_RUN_AS_ROOT=1", "OMPI_ALLOW_RUN_AS_ROOT_CONFIRM=1", "OMPI_MCA_rmaps_base_oversubscribe=1"};
}

// Whether this build can run the tests: without MPI they skip, except where a full run is required (CI).
bool mpi_available() {
  if (Communicator::built_with_mpi() && std::string(MAGICVO_MPIEXEC).size() > 0) return true;
  if (testing::full_run_required()) ADD_FAILURE() << "this build has no MPI (apt-get install libopenmpi-dev openmpi-bin)";
  return false;
}

// The tiny configuration with the settings: Adam, clipping (of the Bi-LSTM's gradients, as the
// paper: clipping everything would hide a wrong gradient scale, as Adam does), dropout on
// (tiny.yaml's 0.2 in and after the Bi-LSTM), a global batch of 4 windows; the ranks' parameters
// compared every 2 steps (a run whose ranks diverge fails).
std::string distributed_config(const fs::path& folder, const std::vector<std::pair<std::string, std::string>>& more = {}) {
  std::vector<std::pair<std::string, std::string>> keys = {
      {"data.batch", "4"}, {"optimizer.type", "adam"}, {"optimizer.learning_rate", "0.001"},
      {"clip.max_norm", "1.0"}, {"clip.scope", "lstm"}, {"distributed.check_every", "2"}};
  keys.insert(keys.end(), more.begin(), more.end());
  return config_with(folder, "distributed", keys);
}

// `magicvo train` on `ranks` processes (1: without mpirun, as a user trains on one device).
std::vector<std::string> train_command(int ranks, const std::string& config, const fs::path& out,
                                       const std::vector<std::string>& extra = {}) {
  std::vector<std::string> arguments;
  if (ranks > 1) arguments = {MAGICVO_MPIEXEC, "-np", std::to_string(ranks), "--oversubscribe", MAGICVO_CLI_PATH};
  else arguments = {MAGICVO_CLI_PATH};
  for (const char* a : {"train", "--quiet", "--config"}) arguments.push_back(a);
  arguments.push_back(config);
  for (const std::string& a : {std::string("--data"), dataset(), std::string("--out"), out.string()})
    arguments.push_back(a);
  arguments.insert(arguments.end(), extra.begin(), extra.end());
  return arguments;
}

// Runs a command to its end; returns its exit status, with its output in `output`.
int run(const std::vector<std::string>& arguments, std::string& output, const fs::path& log) {
  const pid_t pid = spawn_program(arguments, mpi_environment(), log.string());
  int status = 0;
  waitpid(pid, &status, 0);
  output = read_file(log);
  return WIFEXITED(status) ? WEXITSTATUS(status) : -1;
}

void train_steps(int ranks, const std::string& config, const fs::path& out, size_t steps,
                 const std::string& resume = "") {
  std::vector<std::string> extra = {"--max-steps", std::to_string(steps)};
  if (!resume.empty()) extra.insert(extra.end(), {"--resume", resume});
  std::string output;
  const int status = run(train_command(ranks, config, out, extra), output, out.string() + ".output.txt");
  ASSERT_EQ(status, 0) << output;
}

// Every dataset of the checkpoints equal: the parameters, the optimizer's state and the best score
// within `tolerance` relative to the tensor's norm (0: bit for bit); the step, stream and loader
// exactly. Prints the largest relative difference seen.
void expect_same_checkpoint(const std::string& a, const std::string& b, double tolerance) {
  const auto x = contents(a), y = contents(b);
  ASSERT_EQ(x.size(), y.size());
  double worst = 0;
  std::string worst_name;
  for (const auto& [name, values] : x) {
    ASSERT_TRUE(y.count(name)) << name;
    const auto& other = y.at(name);
    ASSERT_EQ(values.size(), other.size()) << name;
    const bool optimizer = name.rfind("/optimizer", 0) == 0;
    const bool computed = name.rfind("/model", 0) == 0 || optimizer || name == "/train/best_score";
    double norm = 0, difference = 0;
    for (size_t i = 0; i < values.size(); ++i) {
      norm += values[i] * values[i];
      difference += (values[i] - other[i]) * (values[i] - other[i]);
    }
    const double relative = norm > 0 ? std::sqrt(difference / norm) : std::sqrt(difference);
    if (relative > worst) worst = relative, worst_name = name;
    if (computed && tolerance > 0)
      EXPECT_LE(relative, tolerance) << name << ": " << a << " against " << b;
    else
      EXPECT_EQ(values, other) << name << ": " << a << " against " << b;
  }
  std::printf("largest relative difference: %.3g (%s)\n", worst, worst_name.c_str());
}

// The loss column of a run's log.
std::vector<std::string> logged_losses(const fs::path& log) {
  std::vector<std::string> losses;
  std::ifstream in(log);
  std::string line;
  std::getline(in, line);
  while (std::getline(in, line)) {
    std::stringstream fields(line);
    std::string step, epoch, loss, norm;
    std::getline(fields, step, ','), std::getline(fields, epoch, ','), std::getline(fields, loss, ',');
    std::getline(fields, norm, ',');
    losses.push_back(loss + "," + norm);
  }
  return losses;
}

// The tests of N ranks against one process are tests of logic (the mean over the global batch,
// each window's dropout stream, every rank's share summed), so they train in double
// (train.precision), where the order of a sum cannot decide them. The two sum the batch's
// gradients in another order (per rank, then across ranks). Reordering a sum of n terms moves it by
// at most 2 n u sum|terms| (u = 2^-53); the longest sums are conv1's, n = 4 windows x 3 pairs x
// 32 x 64 = 24,576: 5.5e-12 of sum|terms|, and 5.5e-9 of the gradient for one whose terms cancel
// to 1/1000 of their magnitudes. Adam turns a gradient's relative error d into at most 2 d lr in
// the step (m and sqrt(v) carry it once each): over 12 steps 24 d lr = 1.3e-10 per element, against
// a tensor norm of at least 12 lr (conv1's bias starts at zero and moves about lr a step): 1.1e-8
// relative; the optimizer's state carries d (m) and 2d (v) = 1.1e-8. A margin of 10x for the
// steps' own growth of differences (a changed weight changes the next gradients; not derived):
// 1e-7. A logic error moves a tensor by 1e-3 or more (the test broken on purpose:
// see docs/testing.md).
constexpr double kRanksTolerance = 1e-7;

std::string double_config(const fs::path& folder) { return distributed_config(folder, {{"train.precision", "double"}}); }

// The logged loss and gradient norm: equal to one unit of their sixth significant digit (the log's
// {:.6g}; the values themselves agree to the tolerance above).
void expect_same_logged(const std::string& a, const std::string& b, size_t step) {
  const double x = std::stod(a), y = std::stod(b);
  const double unit = std::pow(10.0, std::floor(std::log10(std::max(std::abs(x), 1e-300))) - 5);
  EXPECT_LE(std::abs(x - y), unit * (1 + 1e-9)) << "step " << step << ": " << a << " against " << b;
}

TEST(Distributed, TwoRanksOfTwoWindowsTrainAsOneProcessOfFour) {
  if (!mpi_available()) GTEST_SKIP() << "no MPI in this build";
  const fs::path out = scratch("equivalence");
  const std::string config = double_config(out);
  // 8 steps: over the end of epoch 1 (5 steps of 4 windows), so its validation runs split too.
  train_steps(1, config, out / "one", 8);
  train_steps(2, config, out / "two", 8);
  expect_same_checkpoint((out / "one/last.h5").string(), (out / "two/last.h5").string(), kRanksTolerance);
  const auto one = logged_losses(out / "one/train_log.csv"), two = logged_losses(out / "two/train_log.csv");
  ASSERT_EQ(one.size(), 8u);
  ASSERT_EQ(two.size(), 8u);
  for (size_t i = 0; i < one.size(); ++i) {
    const size_t comma = one[i].find(','), comma2 = two[i].find(',');
    expect_same_logged(one[i].substr(0, comma), two[i].substr(0, comma2), i + 1);
    expect_same_logged(one[i].substr(comma + 1), two[i].substr(comma2 + 1), i + 1);
  }
  // Rank 0 alone writes: one set of logs and checkpoints, and the validation of epoch 1 agrees.
  EXPECT_EQ(read_file(out / "one/validation_log.csv").substr(0, 40), read_file(out / "two/validation_log.csv").substr(0, 40));
}

TEST(Distributed, TwoRankRunsRepeatBitForBit) {
  if (!mpi_available()) GTEST_SKIP() << "no MPI in this build";
  const fs::path out = scratch("repeat");
  // Buckets of 5,000 gradients (the tiny model's 84,122 in 20 buckets), exchanged while backward runs.
  const std::string config = distributed_config(out, {{"distributed.bucket_mb", "0.02"}});
  train_steps(2, config, out / "first", 6);
  train_steps(2, config, out / "second", 6);
  expect_same_checkpoint((out / "first/last.h5").string(), (out / "second/last.h5").string(), 0);
  EXPECT_EQ(logged_losses(out / "first/train_log.csv"), logged_losses(out / "second/train_log.csv"));
  // With one bucket after backward the sums are the same, in the same order: the same bits again.
  const std::string sequential = distributed_config(out, {{"distributed.overlap", "false"}});
  train_steps(2, sequential, out / "sequential", 6);
  expect_same_checkpoint((out / "first/last.h5").string(), (out / "sequential/last.h5").string(), 0);
}

TEST(Distributed, AResumedRunContinuesOnAnotherNumberOfRanks) {
  if (!mpi_available()) GTEST_SKIP() << "no MPI in this build";
  const fs::path out = scratch("resize");
  const std::string config = double_config(out);  // see kRanksTolerance
  train_steps(1, config, out / "straight", 12);
  train_steps(2, config, out / "resized", 6);
  train_steps(1, config, out / "resized", 6, (out / "resized/last.h5").string());
  expect_same_checkpoint((out / "straight/last.h5").string(), (out / "resized/last.h5").string(), kRanksTolerance);
  // And the other way: 1 rank, then 3 (a last batch of 4 windows over 3 ranks: 2, 1, 1).
  train_steps(1, config, out / "grown", 6);
  train_steps(3, config, out / "grown", 6, (out / "grown/last.h5").string());
  expect_same_checkpoint((out / "straight/last.h5").string(), (out / "grown/last.h5").string(), kRanksTolerance);
}

// The process of rank `rank` among the children of mpirun `launcher` (Open MPI sets
// OMPI_COMM_WORLD_RANK in each rank's environment).
pid_t rank_process(pid_t launcher, int rank) {
  for (const auto& entry : fs::directory_iterator("/proc")) {
    const std::string name = entry.path().filename().string();
    if (name.find_first_not_of("0123456789") != std::string::npos) continue;
    std::ifstream stat(entry.path() / "stat");
    std::string line;
    std::getline(stat, line);
    const size_t close = line.rfind(')');
    if (close == std::string::npos) continue;
    std::stringstream rest(line.substr(close + 2));
    std::string state;
    pid_t parent = 0;
    rest >> state >> parent;
    if (parent != launcher) continue;
    const std::string environment = read_file(entry.path() / "environ");
    if (environment.find("OMPI_COMM_WORLD_RANK=" + std::to_string(rank) + '\0') != std::string::npos)
      return pid_t(std::stol(name));
  }
  return 0;
}

// A long 2-rank run that saves every 2 steps; returns mpirun's pid once last.h5 exists.
pid_t start_long_run(const fs::path& out, const std::vector<std::pair<std::string, std::string>>& keys = {}) {
  std::vector<std::pair<std::string, std::string>> all = {{"train.epochs", "1000"}, {"train.checkpoint_every", "2"}};
  all.insert(all.end(), keys.begin(), keys.end());
  const std::string config = distributed_config(out, all);
  fs::create_directories(out / "run");
  const pid_t pid = spawn_program(train_command(2, config, out / "run"), mpi_environment(), (out / "output.txt").string());
  EXPECT_TRUE(wait_for([&] { return fs::exists(out / "run/last.h5"); }, 240)) << read_file(out / "output.txt");
  return pid;
}

// Waits up to `seconds` for the process to end; its exit status, or -1 (still running: killed).
int exit_within(pid_t pid, double seconds) {
  int status = 0;
  const bool ended = wait_for([&] { return waitpid(pid, &status, WNOHANG) == pid; }, seconds);
  if (!ended) {
    kill(pid, SIGKILL);
    waitpid(pid, &status, 0);
    return -1;
  }
  return WIFEXITED(status) ? WEXITSTATUS(status) : 128 + WTERMSIG(status);
}

TEST(Distributed, ARankKilledMidRunStopsTheOthersNamingItAndTheLastCheckpointLoads) {
  if (!mpi_available()) GTEST_SKIP() << "no MPI in this build";
  const fs::path out = scratch("killed-rank");
  const pid_t launcher = start_long_run(out);
  const pid_t victim = rank_process(launcher, 1);
  ASSERT_GT(victim, 0) << "no rank 1 among mpirun's children";
  kill(victim, SIGKILL);
  const int status = exit_within(launcher, 60);
  const std::string output = read_file(out / "output.txt");
  EXPECT_NE(status, -1) << "the job was still running 60 s after rank 1 was killed:\n" << output;
  EXPECT_NE(status, 0) << output;
  EXPECT_TRUE(std::regex_search(output, std::regex("rank 1 .*(exited on signal 9|Killed)"))) << output;
  const Config config = load_config((out / "distributed.yaml").string());
  MagicVO<float> model(testing::device(), config.model);
  EXPECT_GE(load_checkpoint<float>((out / "run/last.h5").string(), model, nullptr).step, 2u);
}

TEST(Distributed, ARankThatHangsIsNamedAndTheJobStops) {
  if (!mpi_available()) GTEST_SKIP() << "no MPI in this build";
  const fs::path out = scratch("hung-rank");
  const pid_t launcher = start_long_run(out, {{"distributed.timeout_seconds", "5"}});
  const pid_t victim = rank_process(launcher, 1);
  ASSERT_GT(victim, 0) << "no rank 1 among mpirun's children";
  kill(victim, SIGSTOP);  // alive, but silent
  const int status = exit_within(launcher, 60);
  kill(victim, SIGKILL);
  const std::string output = read_file(out / "output.txt");
  EXPECT_NE(status, -1) << "the job was still running 60 s after rank 1 stopped:\n" << output;
  EXPECT_NE(status, 0) << output;
  EXPECT_TRUE(std::regex_search(output, std::regex("rank 0: .*nothing from rank 1 .* within 5 s"))) << output;
}

// mpirun prints every rank's errors into one stream: an error on one rank says which. Rank 1 is
// given a device that does not exist; rank 0 a real one.
TEST(Distributed, AnErrorOnOneRankNamesTheRank) {
  if (!mpi_available()) GTEST_SKIP() << "no MPI in this build";
  const fs::path out = scratch("rank-error");
  const std::string device = enumerate_devices().at(0).index_label();
  std::string output;
  const int status = run(train_command(2, distributed_config(out), out / "run", {"--device", device + ",99:99"}), output,
                         out / "output.txt");
  EXPECT_NE(status, 0) << output;
  EXPECT_TRUE(std::regex_search(output, std::regex("error: rank 1 of 2: .*99:99"))) << output;
  EXPECT_FALSE(std::regex_search(output, std::regex("error: [^r].*99:99"))) << "an error without its rank:\n" << output;
}

TEST(Distributed, SigtermToOneRankStopsEveryRankAfterTheSameStepWithOneCheckpoint) {
  if (!mpi_available()) GTEST_SKIP() << "no MPI in this build";
  const fs::path out = scratch("sigterm-rank");
  const pid_t launcher = start_long_run(out);
  const pid_t victim = rank_process(launcher, 1);
  ASSERT_GT(victim, 0) << "no rank 1 among mpirun's children";
  kill(victim, SIGTERM);
  const int status = exit_within(launcher, 60);
  const std::string output = read_file(out / "output.txt");
  ASSERT_EQ(status, 0) << output;
  std::smatch found;
  ASSERT_TRUE(std::regex_search(output, found, std::regex("stopped by signal 15 to rank 1 after step (\\d+)"))) << output;
  const uint64_t step = std::stoull(found[1]);
  const Config config = load_config((out / "distributed.yaml").string());
  MagicVO<float> model(testing::device(), config.model);
  EXPECT_EQ(load_checkpoint<float>((out / "run/last.h5").string(), model, nullptr).step, step);
  // One line per step in the log: no rank went on past the step the checkpoint holds.
  EXPECT_EQ(logged_losses(out / "run/train_log.csv").size(), step);
  EXPECT_EQ(std::count(output.begin(), output.end(), '\n') > 0, true);
  EXPECT_EQ(output.find("stopped by", output.find("stopped by") + 1), std::string::npos) << "printed twice:\n" << output;
}

}  // namespace
}  // namespace magicvo
