// Trajectories in TUM's format beside KITTI's, and evo (PyPI's `evo`, an independent
// implementation of the trajectory metrics and formats) reading what predict and eval write and
// scoring it as `magicvo metrics` does.
#include <gtest/gtest.h>

#include <Eigen/Geometry>
#include <filesystem>
#include <fstream>
#include <regex>

#include <fmt/format.h>
#include <nlohmann/json.hpp>

#include "core/error.hpp"
#include "datasets/footage.hpp"
#include "datasets/kitti.hpp"
#include "datasets/synth.hpp"
#include "datasets/tum.hpp"
#include "io/input_file.hpp"
#include "metrics/kitti_metrics.hpp"
#include "test_support.hpp"
#include "trainer_support.hpp"

namespace magicvo {
namespace {

namespace fs = std::filesystem;

// How far two poses that went through files of 10 significant digits ({:.9e}) are apart, in units
// of what the rounding allows (below 1 passes). A position is rounded by at most 5e-10 of itself in
// each file. A quaternion's components by 5e-10 each, and a rotation matrix's entries are sums of
// products of two components with weights up to 2, so each moves by at most 4 * 2 * 5e-10 = 4e-9
// (a KITTI file's entries by 5e-10): 1e-8 bounds a rotation entry, 2e-9 |t| + 1e-12 a position.
double pose_difference(const Pose& a, const Pose& b) {
  const double rotation = (a.topLeftCorner<3, 3>() - b.topLeftCorner<3, 3>()).cwiseAbs().maxCoeff() / 1e-8;
  const Eigen::Vector3d t = b.topRightCorner<3, 1>();
  const double position = (a.topRightCorner<3, 1>() - t).cwiseAbs().maxCoeff() / (2e-9 * t.cwiseAbs().maxCoeff() + 1e-12);
  return std::max(rotation, position);
}

TEST(TumFormat, HoldsKittisPosesWithTimesAndOneSpellingOfEachRotation) {
  const fs::path out = scratch("tum-format");
  auto poses = generate_car_trajectory({200, 3, 10.0});
  // Rotations of every kind, including a half turn (w = 0) and ones whose quaternion has w < 0.
  for (size_t i = 0; i < poses.size(); ++i)
    poses[i].topLeftCorner<3, 3>() =
        Eigen::AngleAxisd(0.05 * double(i), Eigen::Vector3d(1, 2, 3).normalized()).toRotationMatrix() *
        poses[i].topLeftCorner<3, 3>();
  std::vector<double> times(poses.size());
  for (size_t i = 0; i < times.size(); ++i) times[i] = 1305031102.175304 + 0.1 * double(i);
  const std::string path = (out / "t.txt").string();
  write_tum_file(path, poses, times);
  const TimedPoses read = read_tum_file(path);
  ASSERT_EQ(read.poses.size(), poses.size());
  for (size_t i = 0; i < poses.size(); ++i) {
    EXPECT_LT(pose_difference(read.poses[i], poses[i]), 1.0) << "pose " << i;
    EXPECT_NEAR(read.times[i], times[i], 1e-6) << "time " << i;  // 9 decimals written; 1e-6 is TUM's own
  }
  std::ifstream file(path);
  for (std::string line; std::getline(file, line);) {
    const auto fields = tokens_of(line);
    ASSERT_EQ(fields.size(), 8u) << line;
    EXPECT_GE(std::stod(fields[7]), 0.0) << "qw of " << line;
  }
  // Bad files are named with their line.
  std::ofstream(out / "seven.txt") << "0 1 2 3 0 0 0 1\n0.1 1 2 3 0 0 1\n";
  EXPECT_NE(testing::error_of([&] { read_tum_file((out / "seven.txt").string()); }).find("seven.txt:2: 7 fields"),
            std::string::npos);
  std::ofstream(out / "long.txt") << "0 1 2 3 0 0 0 2\n";
  EXPECT_NE(testing::error_of([&] { read_tum_file((out / "long.txt").string()); }).find("long.txt:1: the quaternion"),
            std::string::npos);
  std::ofstream(out / "back.txt") << "# comment\n1 0 0 0 0 0 0 1\n0.5 0 0 0 0 0 0 1\n";
  EXPECT_NE(testing::error_of([&] { read_tum_file((out / "back.txt").string()); }).find("back.txt:3: timestamp 0.5"),
            std::string::npos);
  EXPECT_NE(testing::error_of([&] { write_tum_file(path, poses, {1.0}); }).find("needs a time per pose"),
            std::string::npos);
}

TEST(TumFormat, FramesNamedByTimeGiveTheirTimes) {
  EXPECT_EQ(times_from_names({"/a/1305031102.175304.png", "/a/1305031102.211214.png"}),
            (std::vector<double>{1305031102.175304, 1305031102.211214}));
  // EuRoC: integer nanoseconds.
  const auto euroc = times_from_names({"/b/1403636579763555584.png", "/b/1403636579813555456.png"});
  ASSERT_EQ(euroc.size(), 2u);
  EXPECT_NEAR(euroc[1] - euroc[0], 0.05, 1e-6);
  EXPECT_NEAR(euroc[0], 1403636579.763555584, 1e-6);
  EXPECT_TRUE(times_from_names({"/c/frame_1.png", "/c/frame_2.png"}).empty());
  EXPECT_TRUE(times_from_names({"/c/000001.png", "/c/frame_2.png"}).empty());
  EXPECT_TRUE(times_from_names({"/c/000001.png", "/c/000002.png"}).empty());  // frame numbers, not seconds
  EXPECT_NE(testing::error_of([] { times_from_names({"/d/2.5.png", "/d/2.25.png"}); }).find("2.25.png"),
            std::string::npos);
}

// predict --format tum writes what --format kitti writes, with the sequence's times.txt; a folder
// of images whose names are not times needs --times.
TEST(TumFormat, PredictWritesTheSameTrajectoryWithTheSequencesTimes) {
  const fs::path out = scratch("tum-predict");
  train((out / "run").string(), 2);
  const std::string checkpoint = (out / "run" / "last.h5").string();
  int status = 0;
  std::string output = cli(fmt::format("predict --checkpoint {} --sequence {}/sequences/01 --out {}", checkpoint,
                                       dataset(), (out / "kitti.txt").string()), &status);
  ASSERT_EQ(status, 0) << output;
  output = cli(fmt::format("predict --checkpoint {} --sequence {}/sequences/01 --out {} --format tum", checkpoint,
                           dataset(), (out / "tum.txt").string()), &status);
  ASSERT_EQ(status, 0) << output;
  const auto kitti = read_poses_file((out / "kitti.txt").string());
  const TimedPoses tum = read_tum_file((out / "tum.txt").string());
  const auto times = read_times_file(dataset() + "/sequences/01/times.txt");
  ASSERT_EQ(tum.poses.size(), kitti.size());
  for (size_t i = 0; i < kitti.size(); ++i) {
    EXPECT_LT(pose_difference(tum.poses[i], kitti[i]), 1.0) << "pose " << i;
    EXPECT_NEAR(tum.times[i], times[i], 1e-9) << "time " << i;
  }
  // Images named 000000.png ...: not times.
  const std::string images = dataset() + "/sequences/01/image_2";
  output = cli(fmt::format("predict --checkpoint {} --images {} --out {} --format tum", checkpoint, images,
                           (out / "images.txt").string()), &status);
  EXPECT_NE(status, 0) << output;
  EXPECT_NE(output.find("give --times FILE"), std::string::npos) << output;
  output = cli(fmt::format("predict --checkpoint {} --images {} --out {} --format tum --times {}/sequences/01/times.txt",
                           checkpoint, images, (out / "images.txt").string(), dataset()), &status);
  ASSERT_EQ(status, 0) << output;
  EXPECT_EQ(read_tum_file((out / "images.txt").string()).times, tum.times);
  output = cli(fmt::format("predict --checkpoint {} --images {} --out {} --times {}/sequences/01/times.txt", checkpoint,
                           images, (out / "images2.txt").string(), dataset()), &status);
  EXPECT_NE(status, 0) << output;
  EXPECT_NE(output.find("--times is for --format tum"), std::string::npos) << output;
}

// evo's commands from the tree's venv (scripts/setup.sh makes .venv-evo), or $MAGICVO_EVO_BIN.
std::string evo(const std::string& command) {
  const char* bin = std::getenv("MAGICVO_EVO_BIN");
  return (fs::path(bin ? bin : std::string(MAGICVO_SOURCE_DIR) + "/.venv-evo/bin") / command).string();
}

// evo_ape's RMSE: from the results it saves (stats.json inside a zip), read by the venv's Python.
double evo_ape_rmse(const std::string& arguments, const fs::path& results) {
  std::string output;
  fs::remove(results);
  const std::string command = fmt::format("{} {} --no_warnings --save_results {} 2>&1", evo("evo_ape"), arguments,
                                          results.string());
  if (run_command(command, output) != 0) throw std::runtime_error(command + " failed:\n" + output);
  const std::string read = fmt::format(
      "{} -c \"import json, sys, zipfile; print(repr(json.load(zipfile.ZipFile(sys.argv[1]).open('stats.json'))['rmse']))\" {}",
      evo("python"), results.string());
  if (run_command(read, output) != 0) throw std::runtime_error(read + " failed:\n" + output);
  return std::stod(output);
}

double metrics_ate(const std::string& gt, const std::string& est, const char* align) {
  std::string output;
  const std::string command = fmt::format("{} metrics --gt {} --est {} --align {} --json", MAGICVO_CLI_PATH, gt, est, align);
  if (run_command(command, output) != 0) throw std::runtime_error(command + " failed:\n" + output);
  return nlohmann::json::parse(output)["ate_m"].get<double>();
}

// evo_ape and `magicvo metrics` are two implementations of one definition: the ATE with no, a
// rigid and a similarity alignment (Umeyama's both). Both read the same 10-digit files and solve
// in double, so they agree far inside 1e-6 of the ATE; a swapped axis or a missed alignment
// differs in the first digit.
TEST(Evo, ItsApeEqualsMetricsOnAPerturbedKittiTrajectory) {
  MAGICVO_REQUIRE(fs::exists(evo("evo_ape")), evo("evo_ape") << " is not there (scripts/setup.sh installs evo)");
  const fs::path poses = fs::path(MAGICVO_SHARED_DIR) / "kitti" / "poses" / "07.txt";
  MAGICVO_REQUIRE(fs::exists(poses), poses << " is not there (shared/ is absent)");
  const fs::path out = scratch("evo-kitti");
  // KITTI 07 with each relative motion scaled by 1.03 and turned by a small yaw: drift of every kind.
  const auto gt = read_poses_file(poses.string());
  std::vector<Pose> ortho = gt;
  for (auto& p : ortho) p = testing::orthonormalized(p);
  auto relatives = relative_vectors(ortho);
  for (auto& v : relatives) {
    for (int k = 0; k < 3; ++k) v[k] *= 1.03;
    v[4] += 2e-4;
  }
  write_poses_file((out / "gt.txt").string(), ortho);
  write_poses_file((out / "est.txt").string(), compose_trajectory(relatives, ortho[0]));
  const std::string gt_file = (out / "gt.txt").string(), est_file = (out / "est.txt").string();
  const std::pair<const char*, const char*> alignments[] = {{"none", ""}, {"6dof", "--align"}, {"7dof", "--align --correct_scale"}};
  for (const auto& [ours, theirs] : alignments) {
    const double expected = evo_ape_rmse(fmt::format("kitti {} {} {}", gt_file, est_file, theirs), out / "r.zip");
    const double ate = metrics_ate(gt_file, est_file, ours);
    std::printf("KITTI 07 perturbed, %s: evo_ape %.9f m, magicvo metrics %.9f m\n", ours, expected, ate);
    EXPECT_NEAR(ate, expected, 1e-6 * expected) << ours;
    EXPECT_GT(expected, 0.1) << ours;  // a real error, not two zeros
  }
}

// What eval writes in either format, evo reads: evo_traj counts the poses and measures the path
// as `magicvo` does, and evo_ape on the TUM pair (its association by timestamp) equals metrics
// on the KITTI pair.
TEST(Evo, ReadsEvalsTumAndKittiTrajectoriesAndScoresThemAsMetricsDoes) {
  MAGICVO_REQUIRE(fs::exists(evo("evo_traj")), evo("evo_traj") << " is not there (scripts/setup.sh installs evo)");
  const fs::path out = scratch("evo-eval");
  train((out / "run").string(), 2);
  const std::string checkpoint = (out / "run" / "last.h5").string();
  int status = 0;
  for (const char* format : {"kitti", "tum"}) {
    const std::string output = cli(fmt::format("eval --checkpoint {} --data {} --sequences 01 --format {} --out {}",
                                               checkpoint, dataset(), format, (out / format).string()), &status);
    ASSERT_EQ(status, 0) << output;
  }
  const std::string kitti = (out / "kitti" / "01.txt").string(), tum = (out / "tum" / "01.txt").string(),
                    tum_gt = (out / "tum" / "01_gt.txt").string(), gt = dataset() + "/poses/01.txt";
  const auto poses = read_poses_file(kitti);
  const std::regex infos(R"((\d+) poses, ([0-9.]+)m path length)");
  for (const auto& [format, file] : {std::pair<std::string, std::string>{"kitti", kitti}, {"tum", tum}}) {
    std::string output;
    ASSERT_EQ(run_command(fmt::format("{} {} {} --no_warnings 2>&1", evo("evo_traj"), format, file), output), 0) << output;
    std::smatch match;
    ASSERT_TRUE(std::regex_search(output, match, infos)) << output;
    EXPECT_EQ(std::stoul(match[1]), poses.size()) << format;
    EXPECT_NEAR(std::stod(match[2]), trajectory_length(poses), 1e-3) << format << ": evo prints 3 decimals";
  }
  // evo's reading of the TUM files, written back in KITTI's form by evo_traj itself: the poses of
  // the KITTI files (a quaternion in another order, or of the inverse pose, fails here).
  for (const auto& [tum_file, kitti_file] : {std::pair<std::string, std::string>{tum, kitti}, {tum_gt, gt}}) {
    std::string output;
    const fs::path converted = out / "converted";
    fs::remove_all(converted), fs::create_directories(converted);
    ASSERT_EQ(run_command(fmt::format("cd {} && {} tum {} --save_as_kitti --no_warnings 2>&1", converted.string(),
                                      evo("evo_traj"), tum_file), output), 0) << output;
    const auto theirs = read_poses_file((converted / (fs::path(tum_file).stem().string() + ".kitti")).string());
    const auto ours = read_poses_file(kitti_file);
    ASSERT_EQ(theirs.size(), ours.size()) << tum_file;
    for (size_t i = 0; i < ours.size(); ++i)
      EXPECT_LT(pose_difference(theirs[i], ours[i]), 1.0) << tum_file << " pose " << i;
  }
  for (const auto& [ours, theirs] : {std::pair<const char*, const char*>{"none", ""}, {"7dof", "--align --correct_scale"}}) {
    const double expected = evo_ape_rmse(fmt::format("tum {} {} {}", tum_gt, tum, theirs), out / "r.zip");
    const double ate = metrics_ate(gt, kitti, ours);
    std::printf("eval's 01, %s: evo_ape on the TUM files %.9f m, magicvo metrics on the KITTI files %.9f m\n", ours,
                expected, ate);
    EXPECT_NEAR(ate, expected, 1e-6 * std::max(expected, 1e-3)) << ours;
  }
}

}  // namespace
}  // namespace magicvo
