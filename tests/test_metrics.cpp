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

// kitti-odom-eval's alignments (eval_odom.py): both trajectories from their first pose, then the
// estimate's positions times sum(x.y)/sum(x.x) (scale), or moved by Umeyama's rigid (6dof) or
// similarity (7dof) fit of its positions, its rotations turned with the fit's. Each case below has
// its answer by hand.
TEST(KittiProtocols, AlignmentsFollowKittiOdomEvalsDefinitions) {
  const size_t frames = 301;
  const auto gt = straight(frames, 1.0);
  const double n = double(frames);
  const double half_scale_t = mean_over_segments(frames, 1.0, [](size_t k, double length) {
                                return 0.5 * double(k) / length;
                              }).first;
  // 1. The truth at half its scale, seen from elsewhere: E_i = [R, t] [R_i, 0.5 t_i] with a yaw of
  //    90 degrees and an offset. From its first pose it is the truth at half scale.
  Pose offset = Pose::Identity();
  offset.topLeftCorner<3, 3>() = Eigen::AngleAxisd(kPi / 2, Eigen::Vector3d::UnitY()).toRotationMatrix();
  offset.topRightCorner<3, 1>() = Eigen::Vector3d(3, -2, 7);
  std::vector<Pose> half = straight(frames, 0.5), seen = half;
  for (auto& p : seen) p = offset * p;
  for (const auto& est : {half, seen}) {
    const auto none = evaluate_odometry(gt, est, Alignment::kNone);
    EXPECT_NEAR(none.t_rel_percent, 100 * half_scale_t, 1e-9);
    const auto scale = evaluate_odometry(gt, est, Alignment::kScale);
    EXPECT_NEAR(scale.scale, 2.0, 1e-12);  // sum(0.5 i * i) / sum(0.25 i^2)
    EXPECT_NEAR(scale.t_rel_percent, 0.0, 1e-9);
    EXPECT_NEAR(scale.ate_m, 0.0, 1e-9);
    EXPECT_NEAR(scale.frame_t_error_m, 0.0, 1e-12);
    // 6dof fits position and heading but not size: the relative errors stay, and the positions
    // 0.5 i against i meet best centroid on centroid, leaving 0.5 (i - mean): RMS 0.5 sqrt((n^2 - 1) / 12).
    const auto rigid = evaluate_odometry(gt, est, Alignment::kRigid);
    EXPECT_NEAR(rigid.t_rel_percent, 100 * half_scale_t, 1e-9);
    EXPECT_NEAR(rigid.ate_m, 0.5 * std::sqrt((n * n - 1) / 12), 1e-9);
    EXPECT_DOUBLE_EQ(rigid.scale, 1.0);
    const auto similar = evaluate_odometry(gt, est, Alignment::kSimilarity);
    EXPECT_NEAR(similar.scale, 2.0, 1e-9);
    EXPECT_NEAR(similar.t_rel_percent, 0.0, 1e-9);
    EXPECT_NEAR(similar.ate_m, 0.0, 1e-9);
  }
  // 2. Sideways at half speed: the estimate drives along x, facing z as the truth does. The scale
  //    fit is 0 (x . y = 0 everywhere): the estimate becomes a point at the origin, each segment's
  //    error is the truth's whole chord (k frames: k metres), and the ATE the RMS of i. 7dof turns
  //    the line onto the truth's (ATE 0) and turns the camera with it, so the camera still moves
  //    sideways in its own frame: each segment's error is |(0, 0, k) - (k, 0, 0)| = sqrt(2) k.
  std::vector<Pose> sideways = gt;
  for (size_t i = 0; i < frames; ++i) sideways[i](2, 3) = 0, sideways[i](0, 3) = 0.5 * double(i);
  const double chord = mean_over_segments(frames, 1.0, [](size_t k, double length) { return double(k) / length; }).first;
  const auto scale = evaluate_odometry(gt, sideways, Alignment::kScale);
  EXPECT_NEAR(scale.scale, 0.0, 1e-12);
  EXPECT_NEAR(scale.t_rel_percent, 100 * chord, 1e-9);
  EXPECT_NEAR(scale.ate_m, std::sqrt((n - 1) * (2 * n - 1) / 6), 1e-9);  // sqrt(sum i^2 / n), i < n
  const auto similar = evaluate_odometry(gt, sideways, Alignment::kSimilarity);
  EXPECT_NEAR(similar.scale, 2.0, 1e-9);
  EXPECT_NEAR(similar.ate_m, 0.0, 1e-9);
  EXPECT_NEAR(similar.t_rel_percent, 100 * std::sqrt(2.0) * chord, 1e-9);
  EXPECT_NEAR(similar.r_rel_deg_per_100m, 0.0, 1e-9);
}

// The two means papers report: the devkit's over all segments, and the plain mean of sequences.
TEST(KittiProtocols, TheMeanOfSequencesWeighsEachSequenceTheSame) {
  const auto a = evaluate_odometry(straight(1000, 1.0), straight(1000, 1.02));
  const auto b = evaluate_odometry(straight(300, 1.0), straight(300, 1.10));
  const auto c = evaluate_odometry(straight(50, 1.0), straight(50, 1.5));  // no segment: no rate, but an ATE
  const auto mean = mean_of_sequences({a, b, c});
  EXPECT_NEAR(mean.t_rel_percent, (a.t_rel_percent + b.t_rel_percent) / 2, 1e-12);
  EXPECT_NEAR(mean.r_rel_deg_per_100m, (a.r_rel_deg_per_100m + b.r_rel_deg_per_100m) / 2, 1e-12);
  EXPECT_NEAR(mean.ate_m, (a.ate_m + b.ate_m + c.ate_m) / 3, 1e-12);
  EXPECT_EQ(mean.segments, a.segments + b.segments);
  EXPECT_GT(std::abs(mean.t_rel_percent - combine({a, b, c}).t_rel_percent), 1.0);  // the long one weighs more there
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

// Two folders of XX.txt, as eval writes and the devkit reads them: each sequence, both means, labelled.
TEST(MetricsCommand, FoldersGiveEachSequenceAndBothMeans) {
  namespace fs = std::filesystem;
  const fs::path folder = fs::temp_directory_path() / ("magicvo-metrics-folders-" + std::to_string(::getpid()));
  fs::create_directories(folder / "gt"), fs::create_directories(folder / "est");
  write_poses_file((folder / "gt" / "03.txt").string(), straight(1000, 1.0));
  write_poses_file((folder / "est" / "03.txt").string(), straight(1000, 1.02));
  write_poses_file((folder / "gt" / "05.txt").string(), straight(300, 1.0));
  write_poses_file((folder / "est" / "05.txt").string(), straight(300, 0.5));
  write_poses_file((folder / "gt" / "07.txt").string(), straight(300, 1.0));  // no estimate: not scored
  std::string output;
  ASSERT_EQ(testing::run_command(fmt::format("{} metrics --gt {} --est {} --align scale --json", MAGICVO_CLI_PATH,
                                             (folder / "gt").string(), (folder / "est").string()),
                                 output),
            0)
      << output;
  const auto json = nlohmann::json::parse(output);
  ASSERT_EQ(json["sequences"].size(), 2u) << output;
  EXPECT_EQ(json["sequences"][0]["sequence"], "03");
  EXPECT_EQ(json["sequences"][1]["sequence"], "05");
  EXPECT_EQ(json["alignment"], "scale");
  const auto a = evaluate_odometry(straight(1000, 1.0), straight(1000, 1.02), Alignment::kScale);
  const auto b = evaluate_odometry(straight(300, 1.0), straight(300, 0.5), Alignment::kScale);
  EXPECT_NEAR(json["sequences"][1]["scale"].get<double>(), 2.0, 1e-9);
  EXPECT_NEAR(json["sequences"][0]["t_rel_percent"].get<double>(), a.t_rel_percent, 1e-9);
  EXPECT_NEAR(json["mean"]["t_rel_percent"].get<double>(), combine({a, b}).t_rel_percent, 1e-9);
  EXPECT_NEAR(json["mean_of_sequences"]["ate_m"].get<double>(), (a.ate_m + b.ate_m) / 2, 1e-9);
  EXPECT_TRUE(json["mean"]["scale"].is_null());
  // A sequence asked for that one folder lacks is named; a file against a folder is refused.
  EXPECT_NE(testing::run_command(fmt::format("{} metrics --gt {} --est {} --sequences 03,07", MAGICVO_CLI_PATH,
                                             (folder / "gt").string(), (folder / "est").string()),
                                 output),
            0);
  EXPECT_NE(output.find("sequence 07"), std::string::npos) << output;
  EXPECT_NE(output.find("07.txt"), std::string::npos) << output;
  EXPECT_NE(testing::run_command(fmt::format("{} metrics --gt {} --est {}", MAGICVO_CLI_PATH,
                                             (folder / "gt").string(), (folder / "est" / "03.txt").string()),
                                 output),
            0);
  EXPECT_NE(output.find("give two files or two folders"), std::string::npos) << output;
  fs::remove_all(folder);
}

}  // namespace
}  // namespace magicvo
