// Reliability (issue 33): the checked output path, inputs that are never overwritten, a run folder
// with one owner, and bad input refused by name. The commands run in child processes; the write failures come from a shim
// (support/fail_writes.c, LD_PRELOAD) that fails the creation, a write after N bytes, or the close
// of the files whose path names the file under test, as a disk that fills up or goes away would.
#include <gtest/gtest.h>
#include <sys/file.h>
#include <sys/stat.h>

#include <opencv2/imgcodecs.hpp>

#include <fstream>
#include <regex>

#include "io/input_file.hpp"
#include "datasets/kitti.hpp"
#include "datasets/loader.hpp"
#include "datasets/preflight.hpp"
#include "core/process.hpp"
#include "io/hdf5.hpp"
#include "io/output_file.hpp"
#include "metrics/kitti_metrics.hpp"
#include "test_support.hpp"
#include "trainer_support.hpp"
#include "trainers/checkpoint.hpp"
#include "trainers/config.hpp"
#include "model/magicvo.hpp"
#include "optim/optimizer.hpp"

namespace magicvo {
namespace {

// A tiny run's checkpoint (two steps), made once per test process.
const std::string& checkpoint() {
  static const std::string path = [] {
    const fs::path out = scratch("outputs-run");
    std::string output;
    const int status = testing::run_command(fmt::format("{} train --quiet --config {} --data {} --out {} --max-steps 2",
                                                        MAGICVO_CLI_PATH, kTinyConfig, dataset(), out.string()),
                                            output);
    if (status != 0) throw Error("the tiny run failed: " + output);
    return (out / "last.h5").string();
  }();
  return path;
}

struct Result {
  int status;
  std::string output;
};

// `magicvo <arguments>`, with the files whose path contains `fail_path` failing `at` (create,
// write after `after` bytes, close); no shim when `fail_path` is empty.
Result magicvo(const std::string& arguments, const std::string& fail_path = "", const std::string& at = "",
               size_t after = 0, int open_index = 0) {
  std::string environment;
  if (!fail_path.empty())
    // ASan (scripts/asan.sh) wants its runtime first in the library list; the shim goes first.
    environment = fmt::format(
        "LD_PRELOAD={} MAGICVO_FAIL_PATH={} MAGICVO_FAIL_AT={} MAGICVO_FAIL_AFTER={} {} "
        "ASAN_OPTIONS=\"${{ASAN_OPTIONS:+$ASAN_OPTIONS:}}verify_asan_link_order=0\" ",
        MAGICVO_FAIL_WRITES_SHIM, fail_path, at, after, open_index ? fmt::format("MAGICVO_FAIL_OPEN={}", open_index) : "");
  Result result;
  result.status = testing::run_command(environment + MAGICVO_CLI_PATH + std::string(" ") + arguments, result.output);
  return result;
}

std::vector<std::string> temporaries_in(const fs::path& folder) {
  std::vector<std::string> found;
  for (const auto& entry : fs::recursive_directory_iterator(folder))
    if (entry.path().filename().string().find(".tmp-") != std::string::npos) found.push_back(entry.path().string());
  return found;
}

void write_text(const fs::path& path, const std::string& text) {
  fs::create_directories(path.parent_path());
  std::ofstream(path) << text;
}

// One output kind failed at creation, after `after` bytes, at fsync and at close: each time the command
// exits 1 (no signal) naming the file, leaves no temporary, and the file there keeps its contents.
void expect_each_failure_is_clean(const std::string& arguments, const fs::path& target, const fs::path& folder,
                                  size_t after) {
  const std::string previous = "the previous file\n";
  for (const char* at : {"create", "write", "fsync", "close"}) {
    SCOPED_TRACE(std::string("failing at ") + at + ": " + target.string());
    write_text(target, previous);
    const Result r = magicvo(arguments, target.filename().string(), at, after);
    EXPECT_EQ(r.status, 1) << r.output;  // an error, not a crash (-1) and not a silent 0
    EXPECT_NE(r.output.find(target.string()), std::string::npos) << "the path is named:\n" << r.output;
    const bool io_error = at == std::string("fsync") || at == std::string("close");
    EXPECT_NE(r.output.find(io_error ? "Input/output error" : "No space left on device"),
              std::string::npos)
        << "the system's reason is given:\n" << r.output;
    EXPECT_EQ(temporaries_in(folder), std::vector<std::string>{});
    EXPECT_EQ(read_file(target), previous) << "the file there is unchanged";
  }
}

TEST(Outputs, APosesFileThatCannotBeWrittenFailsTheCommandAndKeepsThePreviousOne) {
  const fs::path out = scratch("fail-poses");
  const std::string sequence = dataset() + "/sequences/01";
  expect_each_failure_is_clean(fmt::format("predict --checkpoint {} --sequence {} --out {}/p.txt --plot {}/p.png",
                                           checkpoint(), sequence, out.string(), out.string()),
                               out / "p.txt", out, 1000);
  // The plot, written after the poses.
  expect_each_failure_is_clean(fmt::format("predict --checkpoint {} --sequence {} --out {}/q.txt --plot {}/q.png",
                                           checkpoint(), sequence, out.string(), out.string()),
                               out / "q.png", out, 2000);
}

TEST(Outputs, EvalsTrajectoriesAndResultsThatCannotBeWrittenFailTheCommand) {
  const fs::path out = scratch("fail-eval");
  const std::string arguments =
      fmt::format("eval --checkpoint {} --data {} --sequences 01 --out {}", checkpoint(), dataset(), out.string());
  expect_each_failure_is_clean(arguments, out / "01.txt", out, 1000);
  expect_each_failure_is_clean(arguments, out / "results.json", out, 100);
}

// A checkpoint is built in memory and written by the checked path: a failure mid-save is an error
// naming it (before, a failing HDF5 write left a handle open and the process died with SIGSEGV in
// HDF5's exit handler), the previous last.h5 stays whole and loads.
TEST(Outputs, ACheckpointThatCannotBeWrittenKeepsThePreviousOneWhole) {
  const fs::path out = scratch("fail-checkpoint");
  const fs::path run = out / "run";
  fs::create_directories(run);
  fs::copy_file(checkpoint(), run / "start.h5");
  std::string error;
  for (const char* at : {"create", "write", "fsync", "close"}) {
    SCOPED_TRACE(std::string("failing at ") + at);
    fs::copy_file(checkpoint(), run / "last.h5", fs::copy_options::overwrite_existing);
    const Result r = magicvo(fmt::format("train --quiet --config {} --data {} --out {} --max-steps 4 --resume {}",
                                         kTinyConfig, dataset(), run.string(), (run / "start.h5").string()),
                             "last.h5", at, 65536);
    EXPECT_EQ(r.status, 1) << r.output;
    EXPECT_NE(r.output.find("checkpoint " + (run / "last.h5").string() + ": not written"), std::string::npos)
        << r.output;
    EXPECT_EQ(temporaries_in(run), std::vector<std::string>{});
    EXPECT_EQ(read_checkpoint_state((run / "last.h5").string()).step, 2u) << "the previous checkpoint, whole";
  }
}

// The training log is appended row by row: a row that cannot be written stops the run naming the
// log (before, the run went on and exited 0 with rows missing).
TEST(Outputs, ATrainingLogThatCannotBeWrittenStopsTheRun) {
  const fs::path out = scratch("fail-log");
  for (const char* at : {"create", "write"}) {
    SCOPED_TRACE(std::string("failing at ") + at);
    const fs::path run = out / at;
    const Result r = magicvo(fmt::format("train --quiet --config {} --data {} --out {} --max-steps 3", kTinyConfig,
                                         dataset(), run.string()),
                             "train_log.csv", at, 100);
    EXPECT_EQ(r.status, 1) << r.output;
    EXPECT_NE(r.output.find("training log " + (run / "train_log.csv").string()), std::string::npos) << r.output;
    EXPECT_NE(r.output.find("No space left on device"), std::string::npos) << r.output;
  }
}

TEST(Outputs, StandardOutputThatCannotBeWrittenFailsTheCommand) {
  std::string output;
  const int status = testing::run_command("{ " + std::string(MAGICVO_CLI_PATH) + " devices >/dev/full; }", output);
  EXPECT_EQ(status, 1) << output;
  EXPECT_NE(output.find("error: writing standard output failed"), std::string::npos) << output;
}

// Unit level: a commit that fails leaves nothing; an uncommitted file leaves nothing; a file is
// never half there.
TEST(Outputs, AnOutputFileIsWrittenWholeOrNotAtAll) {
  const fs::path out = scratch("output-file");
  const std::string path = (out / "a.txt").string();
  write_file(path, "one\n");
  EXPECT_EQ(read_file(path), "one\n");
  {
    OutputFile file(path);
    file.write(std::string_view("two, never committed\n"));
    EXPECT_TRUE(fs::exists(file.temporary()));
  }
  EXPECT_EQ(read_file(path), "one\n");
  EXPECT_EQ(temporaries_in(out), std::vector<std::string>{});
  fs::create_directories(out / "folder");
  EXPECT_NE(testing::error_of([&] { write_file((out / "folder").string(), "x"); }).find("that is a folder"),
            std::string::npos);
  // Stale temporaries: one of a process that has ended is removed, this process's is kept.
  const pid_t child = fork();
  if (child == 0) _exit(0);
  waitpid(child, nullptr, 0);
  write_text(temporary_name(path, child), "left by a killed writer");
  write_text(temporary_name(path, ::getpid()), "mine");
  EXPECT_EQ(remove_stale_temporaries(out.string()), std::vector<std::string>{temporary_name(path, child)});
  EXPECT_TRUE(fs::exists(temporary_name(path, ::getpid())));
}

// --- Inputs are never overwritten ------------------------------------------------------------

TEST(Inputs, NoOutputOfPredictOrEvalMayBeAnInput) {
  const fs::path out = scratch("inputs-sacred");
  const std::string root = dataset(), sequence = root + "/sequences/01", truth = root + "/poses/01.txt";
  const std::string truth_before = read_file(truth), frame = sequence + "/image_2/000003.png";
  const std::string frame_before = read_file(frame);
  struct Case {
    std::string arguments, expected;
  };
  const std::vector<Case> cases = {
      {fmt::format("predict --checkpoint {} --sequence {} --out {}/p.txt --plot {}/p.txt", checkpoint(), sequence,
                   out.string(), out.string()),
       "--out and --plot are one file"},
      {fmt::format("predict --checkpoint {} --sequence {} --out {}", checkpoint(), sequence, truth),
       "is the sequence's ground truth"},
      {fmt::format("predict --checkpoint {} --sequence {} --out {}/p.txt --plot {}", checkpoint(), sequence,
                   out.string(), frame),
       "is a frame"},
      {fmt::format("predict --checkpoint {} --sequence {} --out {}/p.txt --plot {}", checkpoint(), sequence,
                   out.string(), checkpoint()),
       "is the checkpoint"},
      {fmt::format("eval --checkpoint {} --data {} --sequences 01 --out {}/poses", checkpoint(), root, root),
       "is the ground truth of 01"},
  };
  for (const auto& c : cases) {
    SCOPED_TRACE(c.arguments);
    const Result r = magicvo(c.arguments);
    EXPECT_EQ(r.status, 1) << r.output;
    EXPECT_NE(r.output.find(c.expected), std::string::npos) << r.output;
  }
  EXPECT_EQ(read_file(truth), truth_before);
  EXPECT_EQ(read_file(frame), frame_before);
  EXPECT_FALSE(fs::exists(out / "p.txt"));
}

// Where a file is expected, a FIFO, a folder or a device is refused by name instead of blocking
// or reading without end; a config has a size limit.
TEST(Inputs, OnlyRegularFilesAreReadWhereAFileIsExpected) {
  const fs::path out = scratch("inputs-regular");
  const std::string fifo = (out / "fifo").string();
  ASSERT_EQ(::mkfifo(fifo.c_str(), 0644), 0);
  EXPECT_NE(testing::error_of([&] { load_config(fifo); }).find("config " + fifo + ": is a FIFO"), std::string::npos);
  EXPECT_NE(testing::error_of([&] { load_config("/dev/zero"); }).find("is a character device"), std::string::npos);
  EXPECT_NE(testing::error_of([&] { read_poses_file(out.string()); }).find("is a folder"), std::string::npos);
  EXPECT_NE(testing::error_of([&] { read_image_header(fifo); }).find("image " + fifo + ": is a FIFO"),
            std::string::npos);
  write_text(out / "big.yaml", "model:\n  seed: 1\n" + std::string(size_t(1) << 20, '#'));
  EXPECT_NE(testing::error_of([&] { load_config((out / "big.yaml").string()); }).find("larger than 1024 KiB"),
            std::string::npos);
  // The commands: no hang (run_command would wait for ever), an error naming the FIFO.
  const Result metrics = magicvo(fmt::format("metrics --gt {} --est {}", fifo, fifo));
  EXPECT_EQ(metrics.status, 1) << metrics.output;
  EXPECT_NE(metrics.output.find("is a FIFO"), std::string::npos) << metrics.output;
}

// An empty config, a second YAML document and keys without values are refused by name: each used
// to train with defaults (an empty file: the paper-size model, a 2.3 GB checkpoint).
TEST(Inputs, AConfigWithoutSettingsOrWithDroppedTextIsRefused) {
  struct Case {
    std::string text, expected;
  };
  const std::vector<Case> cases = {
      {"", "no settings in it"},
      {"---\n", "no settings in it"},
      {"# only a comment\n", "no settings in it"},
      {"model:\n", "section 'model' is empty"},
      {"data:\n  batch:\n", "data.batch has no value"},
      {"data:\n  batch: ~\n", "data.batch has no value"},
      {"data:\n  batch: 2\n---\ndata:\n  batch: 3\n", "2 YAML documents"},
      {"data:\n  batch: 2\n...\ntrain:\n  epochs: 3\n", "2 YAML documents"},
  };
  for (const auto& c : cases) {
    SCOPED_TRACE(c.text);
    EXPECT_NE(testing::error_of([&] { parse_config(c.text, "c.yaml"); }).find("config c.yaml"), std::string::npos);
    EXPECT_NE(testing::error_of([&] { parse_config(c.text, "c.yaml"); }).find(c.expected), std::string::npos)
        << testing::error_of([&] { parse_config(c.text, "c.yaml"); });
  }
  const Result r = magicvo("train --config /dev/null --out /tmp/never");
  EXPECT_EQ(r.status, 1) << r.output;
  EXPECT_NE(r.output.find("config /dev/null: is a character device"), std::string::npos) << r.output;
}

// Every floating-point option refuses NaN and infinity (CLI11 read them as numbers).
TEST(Inputs, NonFiniteNumbersAreRefusedByEveryOption) {
  for (const std::string arguments : {"tune --minutes nan", "predict --out y --fps inf",
                                      "bench encoder --width-multiplier nan"}) {
    SCOPED_TRACE(arguments);
    const Result r = magicvo(arguments);
    EXPECT_NE(r.status, 0) << r.output;
    EXPECT_NE(r.output.find("must be a finite number"), std::string::npos) << r.output;
  }
  // A finite number out of range is named with the rule, not CLI11's 300-digit upper bound.
  const Result negative = magicvo("predict --out y --fps -1");
  EXPECT_NE(negative.status, 0) << negative.output;
  EXPECT_NE(negative.output.find("--fps: must be 0 or more, got -1"), std::string::npos) << negative.output;
  EXPECT_EQ(negative.output.find("179769"), std::string::npos) << negative.output;
}

// A sequence named twice counted twice (`--sequences 01,01`, `data.train: [00, 00]`).
TEST(Inputs, ASequenceNamedTwiceIsRefused) {
  EXPECT_NE(testing::error_of([] { parse_sequence_list("01,01"); }).find("sequence 01 is named twice"),
            std::string::npos);
  EXPECT_NE(testing::error_of([] { parse_sequence_list("00-03 2"); }).find("sequence 02 is named twice"),
            std::string::npos);
  EXPECT_EQ(parse_sequence_list("00-02,05").size(), 4u);
}

// A list that names no sequence is refused where it is written, naming the file, line and key.
TEST(Inputs, AnEmptySequenceListNamesItsKey) {
  EXPECT_NE(testing::error_of([] { parse_config("data:\n  train: []\n", "e.yaml"); })
                .find("config e.yaml:2: data.train names no sequence; give at least one"),
            std::string::npos);
  EXPECT_NE(testing::error_of([] { parse_config("data:\n  validate: \"\"\n", "e.yaml"); })
                .find("e.yaml:2: data.validate names no sequence"),
            std::string::npos);
  EXPECT_EQ(parse_config("data:\n  test: [04, 05]\n", "e.yaml").data.test, "04 05");
}

// `data check` refuses what the trainer refuses: a grayscale frame among colour ones, times that
// go backwards, a sequence of one frame (each passed before).
TEST(Inputs, DataCheckRefusesWhatTheTrainerRefuses) {
  const fs::path out = scratch("data-check");
  auto copy = [&](const std::string& name) {
    const fs::path root = out / name;
    fs::create_directories(root / "sequences");
    fs::create_directories(root / "poses");
    fs::copy(fs::path(dataset()) / "sequences" / "01", root / "sequences" / "01", fs::copy_options::recursive);
    fs::copy_file(fs::path(dataset()) / "poses" / "01.txt", root / "poses" / "01.txt");
    return root;
  };
  const fs::path gray = copy("gray");
  const cv::Mat frame = cv::imread((gray / "sequences/01/image_2/000004.png").string(), cv::IMREAD_GRAYSCALE);
  cv::imwrite((gray / "sequences/01/image_2/000004.png").string(), frame);
  const fs::path backwards = copy("backwards");
  std::string times = read_file(backwards / "sequences/01/times.txt");
  times.replace(0, times.find('\n'), "5.0");  // frame 0 after frame 1
  write_text(backwards / "sequences/01/times.txt", times);
  const fs::path single = copy("single");
  for (const auto& entry : fs::directory_iterator(single / "sequences/01/image_2"))
    if (entry.path().filename() != "000000.png") fs::remove(entry.path());
  write_text(single / "sequences/01/times.txt", "0.0\n");
  std::string pose = read_file(single / "poses/01.txt");
  write_text(single / "poses/01.txt", pose.substr(0, pose.find('\n') + 1));
  const fs::path fifo = copy("fifo");
  fs::remove(fifo / "sequences/01/image_2/000006.png");
  ASSERT_EQ(::mkfifo((fifo / "sequences/01/image_2/000006.png").c_str(), 0644), 0);
  const std::vector<std::pair<fs::path, std::string>> cases = {
      {fifo, "000006.png: is a FIFO"},  // it blocked `data check` for ever
      {gray, "000004.png: image is 128x64 with 1 channel(s)"},
      {backwards, "times.txt:2: timestamp"},
      {single, "one image: a sequence needs two frames to make a pair"}};
  for (const auto& [root, expected] : cases) {
    const Result r = magicvo("data check --data " + root.string());
    EXPECT_EQ(r.status, 1) << r.output;
    EXPECT_NE(r.output.find(expected), std::string::npos) << r.output;
  }
}

// synth over an existing sequence needs --force, and `--sequence 7` is sequence 07, as
// `--sequences 7` reads it elsewhere.
TEST(Inputs, SynthNeitherReplacesASequenceUnaskedNorNamesItOtherwise) {
  const fs::path out = scratch("synth-force");
  const std::string synth = "synth --out " + out.string() + " --frames 3 --width 32 --height 16 --sequence 7";
  ASSERT_EQ(magicvo(synth).status, 0);
  EXPECT_TRUE(fs::exists(out / "sequences" / "07" / "image_2" / "000002.png"));
  const std::string before = read_file(out / "poses" / "07.txt");
  const Result again = magicvo(synth + " --seed 9");
  EXPECT_EQ(again.status, 1) << again.output;
  EXPECT_NE(again.output.find("pass --force"), std::string::npos) << again.output;
  EXPECT_EQ(read_file(out / "poses" / "07.txt"), before);
  EXPECT_EQ(magicvo(synth + " --seed 9 --force").status, 0);
}

// Checkpoint and weight files are checked on load: floating-point weights only, counters in range,
// sums of squares not negative (an int32 weight was converted, step 2^63 resumed, a negative
// Adagrad sum loaded and gave NaN five steps later).
TEST(Inputs, CheckpointStateIsCheckedOnLoad) {
  const fs::path out = scratch("checkpoint-state");
  {
    Hdf5File file((out / "ints.h5").string(), Hdf5File::Mode::kCreate);
    file.write<int32_t>("/w", {2}, {1, 2});
    file.close();
  }
  Tensor<float> tensor(testing::device(), {2});
  EXPECT_NE(testing::error_of([&] { read_tensor(Hdf5File((out / "ints.h5").string(), Hdf5File::Mode::kRead), "/w", tensor); })
                .find("does not hold floating-point values"),
            std::string::npos);

  const Config config = load_config(kTinyConfig);
  MagicVO<float> model(testing::device(), config.model);
  OptimizerConfig optimizer_config = config.optimizer;
  optimizer_config.schedule_steps = 100;
  auto optimizer = make_optimizer<float>(optimizer_config, model.parameters());
  TrainingState state = load_checkpoint<float>(checkpoint(), model, optimizer.get());
  TrainingState far = state;
  far.step = uint64_t(1) << 63;
  save_checkpoint<float>((out / "far.h5").string(), model, optimizer.get(), far);
  EXPECT_NE(testing::error_of([&] { read_checkpoint_state((out / "far.h5").string()); })
                .find("/train/step = 9223372036854775808 is beyond any run's count"),
            std::string::npos);
  auto sums = optimizer->state();
  ASSERT_FALSE(sums.empty());
  auto values = sums[0].tensor->download();
  values[1] = -1.0f;
  sums[0].tensor->upload(values);
  save_checkpoint<float>((out / "negative.h5").string(), model, optimizer.get(), state);
  EXPECT_NE(testing::error_of([&] { load_checkpoint<float>((out / "negative.h5").string(), model, optimizer.get()); })
                .find("holds a negative value (-1 at element 1): it is a sum of squares"),
            std::string::npos);
}

// Sim(3) against a trajectory that does not move scaled the estimate to a point: ATE 0.000 m. A
// still estimate is well defined: any scale leaves it still, and the best point is the truth's
// centroid, so its ATE is the truth's spread (z = 0..19: sqrt((20^2 - 1) / 12)).
TEST(Inputs, AScaleFitAgainstAStaticTrajectoryIsRefused) {
  const std::vector<Pose> still(20, Pose::Identity());
  std::vector<Pose> moving = still;
  for (size_t i = 0; i < moving.size(); ++i) moving[i](2, 3) = double(i);
  for (const Alignment alignment : {Alignment::kSimilarity, Alignment::kScale}) {
    EXPECT_NE(testing::error_of([&] { evaluate_odometry(still, moving, alignment); })
                  .find("the ground truth does not move"),
              std::string::npos)
        << name_of(alignment);
    EXPECT_EQ(testing::error_of([&] { evaluate_odometry(moving, moving, alignment); }), "");
  }
  EXPECT_EQ(testing::error_of([&] { evaluate_odometry(still, moving, Alignment::kRigid); }), "");
  EXPECT_NEAR(evaluate_odometry(moving, still, Alignment::kSimilarity).ate_m, std::sqrt(399.0 / 12), 1e-12);
  EXPECT_NEAR(evaluate_odometry(moving, still, Alignment::kRigid).ate_m, std::sqrt(399.0 / 12), 1e-12);
  // Scale: the still estimate stays at the truth's first position.
  EXPECT_NEAR(evaluate_odometry(moving, still, Alignment::kScale).ate_m, std::sqrt(19.0 * 39 / 6), 1e-12);
}

// `magicvo trian` said only "A subcommand is required".
TEST(Inputs, AnUnknownCommandIsNamedWithTheNearestOne) {
  const Result r = magicvo("trian --config x");
  EXPECT_EQ(r.status, 2) << r.output;
  EXPECT_NE(r.output.find("unknown command 'trian', did you mean 'train'?"), std::string::npos) << r.output;
}

// Frames of another size among --images were resized without a word; a hidden `.000005.png`
// counted as a frame.
TEST(Inputs, PredictTakesFramesOfOneSizeAndNoHiddenFiles) {
  const fs::path out = scratch("predict-images");
  const fs::path images = out / "images";
  fs::copy(fs::path(dataset()) / "sequences" / "01" / "image_2", images, fs::copy_options::recursive);
  fs::copy_file(images / "000005.png", images / ".000005.png");
  const std::string predict = fmt::format("predict --checkpoint {} --images {} --out {}/p.txt", checkpoint(),
                                          images.string(), out.string());
  const Result fine = magicvo(predict);
  ASSERT_EQ(fine.status, 0) << fine.output;
  EXPECT_NE(fine.output.find("40 images of"), std::string::npos) << "the hidden file is not a frame:\n" << fine.output;
  cv::imwrite((images / "000007.png").string(), cv::Mat(63, 127, CV_8UC3, cv::Scalar(9, 9, 9)));
  const Result odd = magicvo(predict);
  EXPECT_EQ(odd.status, 1) << odd.output;
  EXPECT_NE(odd.output.find("000007.png: image is 127x63"), std::string::npos) << odd.output;
}

// --pretrained with a training checkpoint gets the hint to resume it; datasets of a weights file
// that the model has no place for are listed, not dropped unsaid.
TEST(Inputs, PretrainedFilesAreSaidForWhatTheyHold) {
  const fs::path out = scratch("pretrained-hint");
  const std::string train = fmt::format("train --quiet --config {} --data {} --max-steps 1", kTinyConfig, dataset());
  const Result checkpoint_as_weights =
      magicvo(train + " --out " + (out / "a").string() + " --pretrained " + checkpoint());
  EXPECT_EQ(checkpoint_as_weights.status, 1) << checkpoint_as_weights.output;
  EXPECT_NE(checkpoint_as_weights.output.find("a training checkpoint (it has /format_version and /model): continue its "
                                              "run with --resume"),
            std::string::npos)
      << checkpoint_as_weights.output;
  const Config config = load_config(kTinyConfig);
  MagicVO<float> model(testing::device(), config.model);
  load_checkpoint<float>(checkpoint(), model, nullptr);
  {
    Hdf5File file((out / "encoder.h5").string(), Hdf5File::Mode::kCreate);
    for (const auto& s : model.encoder().state()) write_tensor(file, "/" + s.name, *s.value);
    file.write<float>("/deconv5.0.weight", {2}, {0.5f, 0.5f});
    file.close();
  }
  const Result extra = magicvo("train --config " + kTinyConfig + " --data " + dataset() + " --max-steps 1 --out " +
                               (out / "b").string() + " --pretrained " + (out / "encoder.h5").string());
  EXPECT_EQ(extra.status, 0) << extra.output;
  EXPECT_NE(extra.output.find("1 dataset(s) not in the model, not loaded: deconv5.0.weight"), std::string::npos)
      << extra.output;
}

// One process ignored `distributed.devices` (mpirun refused the same config).
TEST(Inputs, OneProcessUsesTheConfiguredDeviceListAsRankZeroWould) {
  const fs::path out = scratch("devices-one");
  const std::string config = config_with(out, "devices", {{"distributed.devices", "\"99:99\""}});
  const Result r = magicvo(fmt::format("train --quiet --config {} --data {} --out {} --max-steps 1", config, dataset(),
                                       (out / "run").string()));
  EXPECT_EQ(r.status, 1) << r.output;
  EXPECT_NE(r.output.find("99:99"), std::string::npos) << r.output;
}

// std::filesystem's own words reached the user ("filesystem error: cannot create directories:
// File exists [a/b]"): a file where a folder belongs is named as such, and a link that loops is
// named with the system's reason, the path first.
TEST(Inputs, AFileWhereAFolderBelongsAndALinkThatLoopsAreNamed) {
  const fs::path out = scratch("file-for-folder");
  write_text(out / "file", "not a folder\n");
  const Result train = magicvo(fmt::format("train --quiet --config {} --data {} --out {} --max-steps 1", kTinyConfig,
                                           dataset(), (out / "file/run").string()));
  EXPECT_EQ(train.status, 1) << train.output;
  EXPECT_NE(train.output.find(fmt::format("output folder {}: cannot create it: {} is a file, not a folder",
                                          (out / "file/run").string(), (out / "file").string())),
            std::string::npos)
      << train.output;
  const Result predict = magicvo(fmt::format("predict --checkpoint {} --sequence {}/sequences/01 --out {}", checkpoint(),
                                             dataset(), (out / "file/poses.txt").string()));
  EXPECT_EQ(predict.status, 1) << predict.output;
  EXPECT_NE(predict.output.find(fmt::format("cannot create it: {} is a file, not a folder", (out / "file").string())),
            std::string::npos)
      << predict.output;
  fs::create_symlink(out / "loop", out / "loop");
  for (const std::string& arguments : {fmt::format("data check --data {}", (out / "loop").string()),
                                       fmt::format("train --quiet --config {} --data {} --out {} --max-steps 1",
                                                   kTinyConfig, dataset(), (out / "loop/run").string())}) {
    const Result r = magicvo(arguments);
    EXPECT_EQ(r.status, 1) << arguments << ": " << r.output;
    EXPECT_NE(r.output.find((out / "loop").string() + ": "), std::string::npos) << arguments << ": " << r.output;
    EXPECT_NE(r.output.find("Too many levels of symbolic links"), std::string::npos) << arguments << ": " << r.output;
    EXPECT_EQ(r.output.find("filesystem error"), std::string::npos) << arguments << ": " << r.output;
  }
}

// eval takes the dataset from the checkpoint's data.root, which is the path its training was
// given: a relative one read from another folder names no sequence there. Said with where it came
// from and the way out.
TEST(Inputs, ARelativeDataRootFromACheckpointIsSaidToBeOne) {
  const fs::path out = scratch("relative-root");
  const fs::path data = fs::path(dataset());
  std::string output;
  ASSERT_EQ(testing::run_command(fmt::format("cd '{}' && '{}' train --quiet --config '{}' --data '{}' --out '{}' --max-steps 1",
                                             data.parent_path().string(), MAGICVO_CLI_PATH, kTinyConfig,
                                             data.filename().string(), (out / "run").string()),
                                 output),
            0)
      << output;
  fs::create_directories(out / "elsewhere");
  ASSERT_NE(testing::run_command(fmt::format("cd '{}' && '{}' eval --checkpoint '{}' --sequences 01", (out / "elsewhere").string(),
                                             MAGICVO_CLI_PATH, (out / "run/last.h5").string()),
                                 output),
            0);
  EXPECT_NE(output.find(fmt::format("the dataset is the checkpoint's data.root, '{}', a relative path, read here from {}",
                                    data.filename().string(), fs::canonical(out / "elsewhere").string())),
            std::string::npos)
      << output;
  EXPECT_NE(output.find("(--data names another)"), std::string::npos) << output;
  // With --data the same checkpoint evaluates from there.
  EXPECT_EQ(testing::run_command(fmt::format("cd '{}' && '{}' eval --checkpoint '{}' --sequences 01 --data '{}'",
                                             (out / "elsewhere").string(), MAGICVO_CLI_PATH,
                                             (out / "run/last.h5").string(), data.string()),
                                 output),
            0)
      << output;
}

// The memory check had counted the Bi-LSTM and head only: a 2048x4096 input passed it and PoCL
// aborted mid-step. The run's memory plan sums what a step allocates before any of it is: a step
// too large for the device (PoCL's POCL_MEMORY_LIMIT makes it 1 GiB) is refused with both figures
// before step 1, and a step that fits says its plan.
TEST(Inputs, ARunWhoseStepDoesNotFitIsRefusedByItsMemoryPlan) {
  if (!testing::device().info().is_cpu) GTEST_SKIP() << "POCL_MEMORY_LIMIT sets a PoCL CPU device's memory";
  const fs::path out = scratch("memory-plan");
  const std::string config = config_with(out, "large", {{"model.input_height", "1024"}, {"model.input_width", "2048"},
                                                        {"data.cache_frames", "false"}});
  std::string output;
  const int status = testing::run_command(
      fmt::format("POCL_MEMORY_LIMIT=1 {} train --quiet --config {} --data {} --out {} --max-steps 1", MAGICVO_CLI_PATH,
                  config, dataset(), (out / "large").string()),
      output);
  EXPECT_EQ(status, 1) << output;
  EXPECT_TRUE(std::regex_search(output, std::regex("the run's memory plan: a training step of 2 windows of T=3 and "
                                                   "a validation pass of [0-9]+ windows of T=3 at 2048x1024 .* beside the [0-9.]+ MiB of parameters, gradients and "
                                                   "optimizer state, needs [0-9.]+ MiB of device memory; .* has 1024.0 "
                                                   "MiB in all")))
      << output;
  EXPECT_FALSE(fs::exists(out / "large/last.h5"));
  const int fits = testing::run_command(fmt::format("POCL_MEMORY_LIMIT=1 {} train --quiet --config {} --data {} --out {} "
                                                    "--max-steps 1",
                                                    MAGICVO_CLI_PATH, kTinyConfig, dataset(), (out / "tiny").string()),
                                        output);
  EXPECT_EQ(fits, 0) << output;
  EXPECT_TRUE(std::regex_search(output, std::regex("device memory: [0-9.]+ MiB planned of 1024.0 MiB \\(parameters, "
                                                   "gradients and optimizer state [0-9.]+; a training step [0-9.]+; validation "
                                                   "[0-9.]+\\)")))
      << output;
}

// bench memory's arrays were allocated whatever the host had: 16 GiB OOM-killed a 24 GiB machine.
TEST(Inputs, BenchMemoryRefusesWhatTheHostCannotHold) {
  const uint64_t available = host_available_bytes();
  ASSERT_GT(available, 0u);
  const uint64_t megabytes = std::min<uint64_t>(16384, available >> 20);  // 2 to 9 arrays of all of it
  const Result r = magicvo(fmt::format("bench memory --megabytes {}", megabytes));
  EXPECT_EQ(r.status, 1) << r.output;
  EXPECT_NE(r.output.find("of host memory"), std::string::npos) << r.output;
}

// The benchmarks refuse what they cannot measure, by option and before they start: a batch of no
// windows, an encoder wider than any device holds (it overflowed the size of a tensor), and a
// baseline script that is not there (bench step printed the script's failure and exited 0).
TEST(Inputs, TheBenchmarksRefuseWhatTheyCannotMeasure) {
  Result r = magicvo("bench lstm --batch 4,0 --input 8 --hidden 4 --layers 1 --steps 2");
  EXPECT_NE(r.status, 0) << r.output;
  EXPECT_NE(r.output.find("--batch"), std::string::npos) << r.output;
  r = magicvo("bench encoder --width-multiplier 1e30 --height 64 --width 64");
  EXPECT_NE(r.status, 0) << r.output;
  EXPECT_NE(r.output.find("encoder: width multiplier 1e+30 is outside (0, 64]"), std::string::npos) << r.output;
  EXPECT_NE(testing::error_of([] { parse_config("model:\n  encoder_width: 100\n", "w.yaml"); })
                .find("model.encoder_width = 100 is outside [1e-06, 64]"),
            std::string::npos);
  const std::string missing = (scratch("bench-inputs") / "no-such-script.py").string();
  r = magicvo(fmt::format("bench step --config {}/configs/tiny.yaml --torch-script {} --batch 1 --steps 1 --repeats 1",
                          MAGICVO_SOURCE_DIR, missing));
  EXPECT_NE(r.status, 0) << r.output;
  EXPECT_NE(r.output.find("--torch-script " + missing + ": cannot read it"), std::string::npos) << r.output;
  EXPECT_EQ(r.output.find("profiled step"), std::string::npos) << "refused before the step ran:\n" << r.output;
  r = magicvo(fmt::format("bench predict --config {}/configs/tiny.yaml --torch-script {} --repeats 1", MAGICVO_SOURCE_DIR,
                          missing));
  EXPECT_NE(r.status, 0) << r.output;
  EXPECT_NE(r.output.find("--torch-script " + missing + ": cannot read it"), std::string::npos) << r.output;
  EXPECT_EQ(r.output.find("magicvo-cl: forward"), std::string::npos) << "refused before the passes ran:\n" << r.output;
  r = magicvo("bench predict --window 0");
  EXPECT_NE(r.status, 0) << r.output;
  EXPECT_NE(r.output.find("--window"), std::string::npos) << r.output;
}

// A frame cache the host cannot hold is refused before the first frame; a CPU device's memory
// is checked against what the host has available, not the most of the RAM that PoCL reports.
TEST(Inputs, MemoryTheHostCannotGiveIsRefusedByName) {
  const uint64_t available = host_available_bytes();
  ASSERT_GT(available, 0u);
  auto split = std::make_shared<const Split>(open_split(dataset(), {"00"}, true));
  LoaderOptions options;
  options.cache_frames = true;
  options.prefetch = 0;
  // 60 frames of 3 floats a pixel: a side of sqrt(available / 60 / 12) would just fit; twice it does not.
  const size_t side = size_t(2 * std::sqrt(double(available) / 60.0 / 12.0)) + 1;
  EXPECT_NE(testing::error_of([&] { WindowLoader loader(split, {side, side}, NormalizationStats{}, options); })
                .find("data.cache_frames: true would keep 60 frames"),
            std::string::npos);
  options.cache_frames = false;
  EXPECT_EQ(testing::error_of([&] { WindowLoader loader(split, {side, side}, NormalizationStats{}, options); }), "");
  // The batches in flight (those prefetched and the one being prepared) that the host cannot hold:
  // refused before a frame is read. The cache above is 60 frames at this side, four times what the
  // host has; the one batch of 7 frames just passed is under half of it; 4 + 1 batches of 4
  // windows of 4 frames are 80 frames, over five times.
  options.batch = 4, options.steps = 3, options.prefetch = 4;
  EXPECT_NE(testing::error_of([&] { WindowLoader loader(split, {side, side}, NormalizationStats{}, options); })
                .find("loading frames: 5 batches of 4 windows of 4 frames"),
            std::string::npos);
  if (testing::device().info().is_cpu) {
    EXPECT_LE(testing::device().info().global_memory_bytes, available + (uint64_t(1) << 30));
    EXPECT_NE(testing::error_of([&] { testing::device().check_allocation(available + (uint64_t(2) << 30), "a plan"); })
                  .find("a CPU device: the host's memory available when it opened"),
              std::string::npos);
  }
}

// The Python scripts wrote NaN weights, a negative running_var or `--eps nan` with exit status 0,
// and left half-written outputs; now they refuse by name and write whole files or none.
TEST(Inputs, TheConversionScriptsRefuseNonFiniteWeightsAndWriteWholeFiles) {
  const fs::path out = scratch("scripts");
  const std::string python = "/usr/bin/python3";
  std::string output;
  MAGICVO_REQUIRE(testing::run_command(python + " -c 'import torch, h5py'", output) == 0,
                  "Debian's python3-torch and python3-h5py are needed: " + output);
  const std::string scripts = std::string(MAGICVO_SOURCE_DIR) + "/scripts";
  ASSERT_EQ(testing::run_command(fmt::format(
                "{} -c \"import torch; n = float('nan'); "
                "torch.save({{'conv1.0.weight': torch.tensor([[n]]), 'lstm.weight_ih_l0': torch.ones(2), "
                "'fc.0.weight': torch.ones(2)}}, '{}/nan.pt'); "
                "torch.save({{'state_dict': {{'conv1.0.weight': torch.ones(2, 6, 7, 7), 'conv1.1.weight': torch.ones(2), "
                "'conv1.1.bias': torch.ones(2), 'conv1.1.running_mean': torch.ones(2), "
                "'conv1.1.running_var': torch.tensor([1.0, -1.0])}}}}, '{}/negative.pth')\"",
                python, out.string(), out.string()),
            output),
            0)
      << output;
  struct Case {
    std::string command, output_file, expected;
  };
  const std::vector<Case> cases = {
      {fmt::format("{} {}/import_torch.py {}/nan.pt {}/a.h5", python, scripts, out.string(), out.string()), "a.h5",
       "conv1.0.weight holds 1 non-finite value(s)"},
      {fmt::format("{} {}/convert_flownet.py {}/negative.pth {}/b.h5", python, scripts, out.string(), out.string()),
       "b.h5", "conv1.1.running_var holds a negative variance"},
      {fmt::format("{} {}/convert_flownet.py {}/negative.pth {}/c.h5 --eps nan", python, scripts, out.string(),
                   out.string()),
       "c.h5", "must be a finite number above zero"},
  };
  for (const auto& c : cases) {
    SCOPED_TRACE(c.command);
    const int status = testing::run_command(c.command, output);
    EXPECT_NE(status, 0) << output;
    EXPECT_NE(output.find(c.expected), std::string::npos) << output;
    EXPECT_EQ(output.find("Traceback"), std::string::npos) << output;
    EXPECT_FALSE(fs::exists(out / c.output_file));
  }
  EXPECT_EQ(temporaries_in(out), std::vector<std::string>{});
}

// --- A run folder has one owner ----------------------------------------------------------------

TEST(RunFolder, ASecondTrainingIntoTheSameFolderIsRefusedNamingTheHolder) {
  const fs::path run = scratch("run-lock");
  const std::string lock = (run / ".lock").string();
  const int fd = ::open(lock.c_str(), O_RDWR | O_CREAT, 0644);
  ASSERT_GE(fd, 0);
  ASSERT_EQ(::flock(fd, LOCK_EX | LOCK_NB), 0);  // as a training would: this process holds it
  const std::string pid = std::to_string(::getpid()) + "\n";
  ASSERT_EQ(::write(fd, pid.data(), pid.size()), ssize_t(pid.size()));
  const Result r = magicvo(fmt::format("train --quiet --config {} --data {} --out {} --max-steps 1", kTinyConfig,
                                       dataset(), run.string()));
  ::close(fd);
  EXPECT_EQ(r.status, 1) << r.output;
  EXPECT_NE(r.output.find(fmt::format("another training is writing there (PID {} holds", ::getpid())),
            std::string::npos)
      << r.output;
  EXPECT_FALSE(fs::exists(run / "train_log.csv"));
}

TEST(RunFolder, ARunIsNotReplacedWithoutOverwriteNorCutByAnOlderResume) {
  const fs::path out = scratch("run-owner");
  const fs::path run = out / "run";
  const std::string train = fmt::format("train --quiet --config {} --data {} --out {}", kTinyConfig, dataset(),
                                        run.string());
  ASSERT_EQ(magicvo(train + " --max-steps 2").status, 0);
  fs::copy_file(run / "last.h5", out / "step2.h5");
  ASSERT_EQ(magicvo(train + " --max-steps 2 --resume " + (run / "last.h5").string()).status, 0);  // to step 4
  const std::string log_before = read_file(run / "train_log.csv");

  const Result fresh = magicvo(train + " --max-steps 1");
  EXPECT_EQ(fresh.status, 1) << fresh.output;
  EXPECT_NE(fresh.output.find("holds a training run"), std::string::npos) << fresh.output;
  EXPECT_NE(fresh.output.find("--overwrite"), std::string::npos) << fresh.output;

  const Result older = magicvo(train + " --max-steps 2 --resume " + (out / "step2.h5").string());
  EXPECT_EQ(older.status, 1) << older.output;
  EXPECT_NE(older.output.find("holds a run at step 4, newer than --resume"), std::string::npos) << older.output;
  EXPECT_EQ(read_file(run / "train_log.csv"), log_before) << "the newer run's log is not cut";
  EXPECT_EQ(read_checkpoint_state((run / "last.h5").string()).step, 4u);

  // A killed writer's temporary is removed when the folder is next taken, and that is said.
  const pid_t child = fork();
  if (child == 0) _exit(0);
  waitpid(child, nullptr, 0);
  write_text(temporary_name((run / "last.h5").string(), child), std::string(4096, 'x'));
  const Result over = magicvo(train + " --max-steps 1 --overwrite");
  EXPECT_EQ(over.status, 0) << over.output;
  EXPECT_NE(over.output.find("a temporary file left by a process that no longer runs"), std::string::npos)
      << over.output;
  EXPECT_NE(over.output.find("--overwrite: removed " + (run / "last.h5").string()), std::string::npos) << over.output;
  EXPECT_EQ(read_checkpoint_state((run / "last.h5").string()).step, 1u);
  EXPECT_EQ(temporaries_in(run), std::vector<std::string>{});

  const Result both = magicvo(train + " --max-steps 2 --resume " + (run / "last.h5").string() + " --pretrained " +
                              (out / "step2.h5").string());
  EXPECT_EQ(both.status, 1) << both.output;
  EXPECT_NE(both.output.find("--pretrained starts a new run"), std::string::npos) << both.output;
}

}  // namespace
}  // namespace magicvo
