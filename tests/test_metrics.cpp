// The KITTI odometry metric on hand-made trajectories whose errors follow from the definition, and
// on the real KITTI trajectories with perturbed copies when ../shared/kitti/poses is there.
#include <gtest/gtest.h>

#include <cmath>
#include <filesystem>
#include <fstream>

#include <fmt/format.h>
#include <nlohmann/json.hpp>

#include "core/error.hpp"
#include "datasets/kitti.hpp"
#include "metrics/kitti_metrics.hpp"
#include "core/math.hpp"
#include "test_support.hpp"

namespace magicvo {
namespace {



// A straight drive along z at `step` metres per frame.
std::vector<Pose> straight(size_t frames, double step) {
  std::vector<Pose> poses(frames, Pose::Identity());
  for (size_t i = 0; i < frames; ++i) poses[i](2, 3) = step * double(i);
  return poses;
}

// The frames a segment of `length` spans on a straight drive of `step` per frame, by the devkit's
// rule (the end is the first frame whose distance exceeds start + length).
size_t frames_spanned(double length, double step) { return size_t(std::floor(length / step)) + 1; }

// The mean of `error(n, length)` over every segment the devkit takes from a straight drive of
// `frames` frames at `step` per frame (first frames every 10, lengths 100..800 m), and the count.
template <typename Error>
std::pair<double, size_t> mean_over_segments(size_t frames, double step, Error error) {
  double sum = 0;
  size_t segments = 0;
  for (double length = 100; length <= 800; length += 100) {
    const size_t n = frames_spanned(length, step);
    for (size_t first = 0; first < frames; first += 10)
      if (first + n < frames) {
        sum += error(n, length);
        ++segments;
      }
  }
  return {sum / double(segments), segments};
}

TEST(KittiMetric, PureScaleErrorGivesItsPercentage) {
  const double step = 1.3, scale = 1.05;
  const auto gt = straight(1000, step);
  auto est = straight(1000, step * scale);
  const OdometryErrors e = evaluate_odometry(gt, est);
  // Every segment: the estimate's displacement is scale * the truth's, so |t_err| = 0.05 * chord,
  // and the chord is n * step for n frames spanned: t = 0.05 * n * step / length.
  const auto [expected, segments] =
      mean_over_segments(1000, step, [&](size_t n, double length) { return (scale - 1) * double(n) * step / length; });
  EXPECT_EQ(e.segments, segments);
  EXPECT_NEAR(e.t_rel_percent, 100 * expected, 1e-9);
  EXPECT_NEAR(e.r_rel_deg_per_100m, 0.0, 1e-9);
  EXPECT_GT(e.t_rel_percent, 5.0);  // chord slightly above the nominal length
  EXPECT_LT(e.t_rel_percent, 5.1);
}

TEST(KittiMetric, ConstantYawDriftGivesItsRotationRate) {
  // The estimate turns by delta per frame about the vertical axis while the truth drives straight:
  // over a segment of n frames the rotation error is n * delta, divided by the nominal length.
  const double step = 1.3, delta = 0.001;
  const auto gt = straight(1200, step);
  std::vector<PoseVector> relatives(1199, PoseVector{0, 0, step, 0, delta, 0});
  const auto est = compose_trajectory(relatives);
  const OdometryErrors e = evaluate_odometry(gt, est);
  const auto [expected, segments] =
      mean_over_segments(1200, step, [&](size_t n, double length) { return double(n) * delta / length; });
  EXPECT_EQ(e.segments, segments);
  EXPECT_NEAR(e.r_rel_deg_per_100m, 100 * 180 / kPi * expected, 1e-8);
  EXPECT_NEAR(e.frame_r_error_deg, delta * 180 / kPi, 1e-9);
}

TEST(KittiMetric, AteUnalignedAndAligned) {
  const auto gt = straight(300, 1.0);
  auto shifted = gt;
  for (auto& p : shifted) p(0, 3) += 1.0;  // one metre to the side, all along
  EXPECT_NEAR(evaluate_odometry(gt, shifted).ate_m, 1.0, 1e-12);
  EXPECT_NEAR(evaluate_odometry(gt, shifted, Alignment::kRigid).ate_m, 0.0, 1e-9);
  auto scaled = straight(300, 1.1);
  EXPECT_GT(evaluate_odometry(gt, scaled, Alignment::kRigid).ate_m, 1.0);
  EXPECT_NEAR(evaluate_odometry(gt, scaled, Alignment::kSimilarity).ate_m, 0.0, 1e-9);
}

TEST(KittiMetric, MeanIsOverAllSegmentsNotOverLengths) {
  // Two sequences of different lengths combined: the mean weights every segment equally.
  const auto a = evaluate_odometry(straight(1000, 1.0), straight(1000, 1.02));
  const auto b = evaluate_odometry(straight(300, 1.0), straight(300, 1.10));
  const auto both = combine({a, b});
  EXPECT_EQ(both.segments, a.segments + b.segments);
  EXPECT_NEAR(both.t_rel_percent, (a.t_rel_percent * a.segments + b.t_rel_percent * b.segments) / both.segments, 1e-9);
}

TEST(KittiMetric, DifferentLengthsAreAnError) {
  try {
    evaluate_odometry(straight(10, 1), straight(9, 1));
    FAIL();
  } catch (const Error& error) {
    EXPECT_NE(std::string(error.what()).find("10 poses, the estimate 9"), std::string::npos);
  }
}

TEST(KittiMetric, RealTrajectoriesWithPerturbedCopies) {
  const std::filesystem::path folder = std::filesystem::path(MAGICVO_SHARED_DIR) / "kitti" / "poses";
  MAGICVO_REQUIRE(std::filesystem::is_directory(folder), folder << " is not there (shared/ is absent)");
  for (const char* id : {"00", "05", "07"}) {
    const auto gt = read_poses_file((folder / (std::string(id) + ".txt")).string());
    EXPECT_NEAR(evaluate_odometry(gt, gt).t_rel_percent, 0.0, 1e-6) << id;
    // Every relative translation 2% too long, rotations untouched: each segment's error is then
    // 2% of its chord |t(inv(G_f) G_l)|, at most 2% of its length (equal on straight segments).
    std::vector<Pose> ortho = gt;
    for (auto& p : ortho) p = testing::orthonormalized(p);
    auto scaled = relative_vectors(ortho);
    for (auto& v : scaled)
      for (int k = 0; k < 3; ++k) v[k] *= 1.02;
    const auto perturbed = compose_trajectory(scaled, ortho[0]);
    const auto e = evaluate_odometry(ortho, perturbed);
    std::printf("KITTI %s, translations +2%%: t_rel %.4f %%, r_rel %.2e deg/100 m, %zu segments\n", id, e.t_rel_percent,
                e.r_rel_deg_per_100m, e.segments);
    double expected = 0;
    for (const auto& segment : e.segment_errors)
      expected += 0.02 * (ortho[segment.first_frame].inverse() * ortho[segment.last_frame]).topRightCorner<3, 1>().norm() /
                  segment.length;
    EXPECT_NEAR(e.t_rel_percent, 100 * expected / e.segments, 1e-6) << id;
    EXPECT_LE(e.t_rel_percent, 2.0 + 1e-6) << id;
    EXPECT_LT(e.r_rel_deg_per_100m, 1e-4) << id;
  }
}

TEST(MetricsCommand, JsonKeysAndBadFiles) {
  namespace fs = std::filesystem;
  const fs::path folder = fs::temp_directory_path() / ("magicvo-metrics-" + std::to_string(::getpid()));
  fs::create_directories(folder);
  write_poses_file((folder / "gt.txt").string(), straight(400, 1.0));
  write_poses_file((folder / "est.txt").string(), straight(400, 1.01));
  std::string output;
  ASSERT_EQ(testing::run_command(fmt::format("{} metrics --gt {} --est {} --json", MAGICVO_CLI_PATH,
                                             (folder / "gt.txt").string(), (folder / "est.txt").string()),
                                 output),
            0)
      << output;
  const auto json = nlohmann::json::parse(output);
  for (const char* key : {"t_rel_percent", "r_rel_deg_per_100m", "ate_m", "segments"})
    EXPECT_TRUE(json.contains(key)) << key << " in " << output;
  EXPECT_NEAR(json["t_rel_percent"].get<double>(), 1.0, 0.02);
  // A short line and a NaN: the command fails naming the file and line.
  std::ofstream(folder / "bad.txt") << "1 0 0 0 0 1 0 0 0 0 1 0\n1 0 0 0 0 1 0 0 0 0 1\n";
  EXPECT_NE(testing::run_command(fmt::format("{} metrics --gt {} --est {}", MAGICVO_CLI_PATH,
                                             (folder / "gt.txt").string(), (folder / "bad.txt").string()),
                                 output),
            0);
  EXPECT_NE(output.find("bad.txt:2: 11 fields"), std::string::npos) << output;
  std::ofstream(folder / "nan.txt") << "1 0 0 nan 0 1 0 0 0 0 1 0\n";
  EXPECT_NE(testing::run_command(fmt::format("{} metrics --gt {} --est {}", MAGICVO_CLI_PATH,
                                             (folder / "nan.txt").string(), (folder / "est.txt").string()),
                                 output),
            0);
  EXPECT_NE(output.find("nan.txt:1: field 4 is not finite"), std::string::npos) << output;
  fs::remove_all(folder);
}

}  // namespace
}  // namespace magicvo
