// Pose geometry: Euler angles, relative poses and their composition, on generated trajectories and
// on the real KITTI trajectories when ../shared/kitti/poses is there.
#include <gtest/gtest.h>

#include <cmath>
#include <filesystem>

#include <fmt/format.h>

#include "core/random.hpp"
#include "datasets/kitti.hpp"
#include "datasets/synth.hpp"
#include "core/math.hpp"
#include "test_support.hpp"

namespace magicvo {
namespace {



TEST(Geometry, EulerRoundTripIncludingAnglesNearPi) {
  HostRandom random(1);
  std::vector<Eigen::Vector3d> angles = {{0, kPi - 1e-9, 0},      {0, -kPi + 1e-9, 0}, {0.3, 3.1415, -3.1415},
                                         {-0.2, -3.14159, 3.14159}, {1.5, 0.5, -0.5},  {-1.5, 2.0, 1.0},
                                         {0, 0, 0}};
  for (int i = 0; i < 1000; ++i)
    angles.push_back({random.uniform(-1.55, 1.55), random.uniform(-kPi, kPi), random.uniform(-kPi, kPi)});
  for (const auto& a : angles) {
    const Eigen::Matrix3d r = rotation_from_euler(a[0], a[1], a[2]);
    const Eigen::Vector3d back = euler_from_rotation(r);
    // Angles near +-pi may come back as their twin on the other side: compare the rotations, and
    // the angles modulo 2 pi.
    EXPECT_LT((rotation_from_euler(back[0], back[1], back[2]) - r).cwiseAbs().maxCoeff(), 1e-12);
    for (int k = 0; k < 3; ++k) {
      const double difference = std::remainder(back[k] - a[k], 2 * kPi);
      EXPECT_LT(std::abs(difference), 1e-8) << "angle " << k << " of " << a.transpose();
    }
  }
}

TEST(Geometry, ConventionIsYawAboutYThenPitchThenRoll) {
  // A pure yaw of +90 degrees turns the camera's forward axis z onto +x (to the right).
  const Eigen::Matrix3d yaw = rotation_from_euler(0, kPi / 2, 0);
  EXPECT_LT((yaw * Eigen::Vector3d::UnitZ() - Eigen::Vector3d::UnitX()).norm(), 1e-12);
  // R = Ry * Rx * Rz, composed by hand.
  const double rx = 0.1, ry = -0.7, rz = 0.3;
  Eigen::Matrix3d x, y, z;
  x << 1, 0, 0, 0, std::cos(rx), -std::sin(rx), 0, std::sin(rx), std::cos(rx);
  y << std::cos(ry), 0, std::sin(ry), 0, 1, 0, -std::sin(ry), 0, std::cos(ry);
  z << std::cos(rz), -std::sin(rz), 0, std::sin(rz), std::cos(rz), 0, 0, 0, 1;
  EXPECT_LT((rotation_from_euler(rx, ry, rz) - y * x * z).cwiseAbs().maxCoeff(), 1e-15);
}

double max_trajectory_error(const std::vector<Pose>& poses) {
  const auto rebuilt = compose_trajectory(relative_vectors(poses), poses.front());
  double worst = 0;
  for (size_t i = 0; i < poses.size(); ++i) worst = std::max(worst, (rebuilt[i] - poses[i]).cwiseAbs().maxCoeff());
  return worst;
}

TEST(Geometry, RelativePosesComposeBackIntoTheTrajectory) {
  for (uint64_t seed = 1; seed <= 3; ++seed) {
    const auto poses = generate_car_trajectory({1500, seed, 10.0});
    EXPECT_LT(max_trajectory_error(poses), 1e-9) << "seed " << seed;
    const Pose p = poses[700];
    EXPECT_LT((rigid_inverse(p) * p - Pose::Identity()).cwiseAbs().maxCoeff(), 1e-12);
  }
}

TEST(Geometry, RealKittiTrajectoriesRoundTrip) {
  const std::filesystem::path folder = std::filesystem::path(MAGICVO_SHARED_DIR) / "kitti" / "poses";
  MAGICVO_REQUIRE(std::filesystem::is_directory(folder), folder << " is not there (shared/ is absent)");
  // The files print rotations to 7 digits, a little off orthonormal, which Euler angles cannot
  // carry: the round trip is exact for the nearest true rotations, and the raw files' drift is
  // printed for information.
  double worst = 0, worst_raw = 0;
  for (int sequence = 0; sequence <= 10; ++sequence) {
    auto poses = read_poses_file((folder / fmt::format("{:02d}.txt", sequence)).string());
    worst_raw = std::max(worst_raw, max_trajectory_error(poses));
    for (auto& pose : poses) pose = testing::orthonormalized(pose);
    const double error = max_trajectory_error(poses);
    worst = std::max(worst, error);
    EXPECT_LT(error, 1e-8) << "sequence " << sequence;  // metres (and rotation entries), over up to 4661 steps
  }
  std::printf("largest round-trip error over KITTI 00-10: %.3g (raw files, not orthonormal: %.3g)\n", worst, worst_raw);
  RecordProperty("max_round_trip_error", std::to_string(worst));
}

// The generator's motion against the real trajectories: each statistic of 2,000-frame generated
// trajectories falls within the range the eleven KITTI sequences span (with a margin for the
// highway sequence 01 and the straight sequence 04, which set the extremes).
TEST(Trajectory, GeneratedMotionIsInKittisRanges) {
  const std::filesystem::path folder = std::filesystem::path(MAGICVO_SHARED_DIR) / "kitti" / "poses";
  MAGICVO_REQUIRE(std::filesystem::is_directory(folder), folder << " is not there (shared/ is absent)");
  TrajectoryStatistics low, high;
  low.mean_speed = low.p95_speed = low.mean_abs_yaw_rate = low.p95_abs_yaw_rate = low.pitch_rate_std =
      low.roll_rate_std = 1e9;
  for (int sequence = 0; sequence <= 10; ++sequence) {
    const auto s = trajectory_statistics(read_poses_file((folder / fmt::format("{:02d}.txt", sequence)).string()));
    low.mean_speed = std::min(low.mean_speed, s.mean_speed), high.mean_speed = std::max(high.mean_speed, s.mean_speed);
    low.p95_speed = std::min(low.p95_speed, s.p95_speed), high.p95_speed = std::max(high.p95_speed, s.p95_speed);
    low.mean_abs_yaw_rate = std::min(low.mean_abs_yaw_rate, s.mean_abs_yaw_rate);
    high.mean_abs_yaw_rate = std::max(high.mean_abs_yaw_rate, s.mean_abs_yaw_rate);
    low.p95_abs_yaw_rate = std::min(low.p95_abs_yaw_rate, s.p95_abs_yaw_rate);
    high.p95_abs_yaw_rate = std::max(high.p95_abs_yaw_rate, s.p95_abs_yaw_rate);
    low.pitch_rate_std = std::min(low.pitch_rate_std, s.pitch_rate_std);
    high.pitch_rate_std = std::max(high.pitch_rate_std, s.pitch_rate_std);
    low.roll_rate_std = std::min(low.roll_rate_std, s.roll_rate_std);
    high.roll_rate_std = std::max(high.roll_rate_std, s.roll_rate_std);
    high.stopped_fraction = std::max(high.stopped_fraction, s.stopped_fraction);
  }
  for (uint64_t seed = 1; seed <= 4; ++seed) {
    const auto s = trajectory_statistics(generate_car_trajectory({2000, seed, 10.0}));
    std::printf("seed %llu: speed mean %.1f p95 %.1f, stopped %.3f, |yaw rate| mean %.1f p95 %.1f, pitch %.2f roll %.2f\n",
                (unsigned long long)seed, s.mean_speed, s.p95_speed, s.stopped_fraction, s.mean_abs_yaw_rate,
                s.p95_abs_yaw_rate, s.pitch_rate_std, s.roll_rate_std);
    EXPECT_GE(s.mean_speed, low.mean_speed) << seed;
    EXPECT_LE(s.mean_speed, high.mean_speed) << seed;
    EXPECT_GE(s.p95_speed, low.p95_speed) << seed;
    EXPECT_LE(s.p95_speed, high.p95_speed) << seed;
    EXPECT_GE(s.mean_abs_yaw_rate, low.mean_abs_yaw_rate) << seed;
    EXPECT_LE(s.mean_abs_yaw_rate, high.mean_abs_yaw_rate) << seed;
    EXPECT_GE(s.p95_abs_yaw_rate, low.p95_abs_yaw_rate) << seed;
    EXPECT_LE(s.p95_abs_yaw_rate, high.p95_abs_yaw_rate) << seed;
    EXPECT_GE(s.pitch_rate_std, 0.5 * low.pitch_rate_std) << seed;
    EXPECT_LE(s.pitch_rate_std, high.pitch_rate_std) << seed;
    EXPECT_GE(s.roll_rate_std, 0.5 * low.roll_rate_std) << seed;
    EXPECT_LE(s.roll_rate_std, high.roll_rate_std) << seed;
    EXPECT_LE(s.stopped_fraction, std::max(0.08, 1.5 * high.stopped_fraction)) << seed;
  }
}

// The camera rides ahead of the rear axle the car turns about, so in a turn it also moves sideways:
// the statistics' fit finds the distance the generator was given, and 0 for a camera on the axle.
TEST(Trajectory, CameraAheadOfTheAxleMovesSidewaysInTurns) {
  for (double ahead : {0.0, 0.6, 1.4}) {
    const auto poses = generate_car_trajectory({3000, 2, 10.0, ahead});
    EXPECT_EQ(poses.front(), Pose::Identity()) << ahead;
    EXPECT_NEAR(trajectory_statistics(poses).camera_ahead_m, ahead, 0.03) << ahead;
  }
  // Drawn from the seed otherwise, within 0.5-1.5 m.
  int told = 0;
  for (uint64_t seed = 1; seed <= 6; ++seed) {
    const double drawn = trajectory_statistics(generate_car_trajectory({3000, seed, 10.0})).camera_ahead_m;
    if (std::isnan(drawn)) continue;  // a highway: too few turns to tell
    ++told;
    EXPECT_GE(drawn, 0.45) << seed;
    EXPECT_LE(drawn, 1.55) << seed;
  }
  EXPECT_GE(told, 4);
}

// The attitude figures on hand-made trajectories at 10 Hz: a camera 1.2 deg down on a car that
// pitches up 0.3 deg per m/s^2 as it speeds up and slows down on a level road, and one that rolls
// 0.8 deg per m/s^2 out of weaving turns at 9 m/s. The fits find what was put in.
TEST(Trajectory, AttitudeFiguresRecoverTheirMakings) {
  const double degree = kPi / 180, dt = 0.1;
  std::vector<Pose> pitching, rolling;
  double z = 0, x = 0, heading = 0;
  for (int i = 0; i < 2000; ++i) {
    const double t = i * dt;
    const double acceleration = 2 * 0.5 * std::cos(0.5 * t);  // speed 8 + 2 sin(0.5 t)
    Pose pose = Pose::Identity();
    pose.topLeftCorner<3, 3>() = rotation_from_euler((-1.2 + 0.3 * acceleration) * degree, 0, 0);
    pose(2, 3) = z;
    pitching.push_back(pose);
    z += (8 + 2 * std::sin(0.5 * (t + dt / 2))) * dt;
  }
  for (int i = 0; i < 2000; ++i) {
    const double curvature = 0.02 * std::sin(0.3 * i * dt), speed = 9;
    Pose pose = Pose::Identity();
    pose.topLeftCorner<3, 3>() = rotation_from_euler(0, heading, -0.8 * degree * curvature * speed * speed);
    pose(0, 3) = x, pose(2, 3) = z;
    rolling.push_back(pose);
    x += speed * dt * std::sin(heading), z += speed * dt * std::cos(heading);
    heading += curvature * speed * dt;
  }
  const auto p = trajectory_statistics(pitching), r = trajectory_statistics(rolling);
  EXPECT_NEAR(p.pitch_against_travel, -1.2, 0.02);
  EXPECT_NEAR(p.pitch_per_acceleration, 0.3, 0.01);
  EXPECT_NEAR(p.roll_per_lateral_acceleration, 0.0, 1e-9);  // no turning
  EXPECT_NEAR(r.roll_per_lateral_acceleration, -0.8, 0.03);
  EXPECT_NEAR(r.pitch_against_travel, 0.0, 0.02);
}

// Generated motion spans KITTI's: for each figure, the range of twelve generated 2,000-frame
// trajectories (urban, residential and highway roads) overlaps at least half of the range of the
// eleven KITTI sequences (the generator before road profiles covered 14 % of KITTI's mean speeds;
// recipe v3, before bends and slow driving, none of KITTI's turning above 7 m/s).
TEST(Trajectory, GeneratedMotionCoversKittisSpread) {
  const std::filesystem::path folder = std::filesystem::path(MAGICVO_SHARED_DIR) / "kitti" / "poses";
  MAGICVO_REQUIRE(std::filesystem::is_directory(folder), folder << " is not there (shared/ is absent)");
  using Figure = double (*)(const TrajectoryStatistics&);
  const std::vector<std::pair<const char*, Figure>> figures = {
      {"speed mean", [](const TrajectoryStatistics& s) { return s.mean_speed; }},
      {"speed p95", [](const TrajectoryStatistics& s) { return s.p95_speed; }},
      {"stopped share", [](const TrajectoryStatistics& s) { return s.stopped_fraction; }},
      {"|yaw rate| mean", [](const TrajectoryStatistics& s) { return s.mean_abs_yaw_rate; }},
      {"|yaw rate| p95", [](const TrajectoryStatistics& s) { return s.p95_abs_yaw_rate; }},
      {"pitch rate sd", [](const TrajectoryStatistics& s) { return s.pitch_rate_std; }},
      {"roll rate sd", [](const TrajectoryStatistics& s) { return s.roll_rate_std; }},
      {"turning fast", [](const TrajectoryStatistics& s) { return s.fast_turning_fraction; }},
      {"turning slowly", [](const TrajectoryStatistics& s) { return s.slow_turning_fraction; }},
      {"corners", [](const TrajectoryStatistics& s) { return s.corner_fraction; }},
      {"yaw accel p95", [](const TrajectoryStatistics& s) { return s.p95_yaw_acceleration; }},
      {"camera ahead", [](const TrajectoryStatistics& s) { return s.camera_ahead_m; }},
      {"pitch vs travel", [](const TrajectoryStatistics& s) { return s.pitch_against_travel; }},
      {"squat", [](const TrajectoryStatistics& s) { return s.pitch_per_acceleration; }},
      {"roll per lat acc", [](const TrajectoryStatistics& s) { return s.roll_per_lateral_acceleration; }},
  };
  std::vector<TrajectoryStatistics> kitti, generated;
  for (int sequence = 0; sequence <= 10; ++sequence)
    kitti.push_back(trajectory_statistics(read_poses_file((folder / fmt::format("{:02d}.txt", sequence)).string())));
  for (uint64_t seed = 1; seed <= 12; ++seed)
    generated.push_back(trajectory_statistics(generate_car_trajectory({2000, seed, 10.0})));
  for (const auto& [name, figure] : figures) {
    auto range = [&, f = figure](const std::vector<TrajectoryStatistics>& all) {
      double lo = 1e300, hi = -1e300;
      for (const auto& s : all)
        if (std::isfinite(f(s))) lo = std::min(lo, f(s)), hi = std::max(hi, f(s));  // NaN: too few turns to tell
      return std::pair<double, double>{lo, hi};
    };
    const auto [k_lo, k_hi] = range(kitti);
    const auto [g_lo, g_hi] = range(generated);
    const double overlap = std::max(0.0, std::min(k_hi, g_hi) - std::max(k_lo, g_lo));
    std::printf("%-16s KITTI %.3f-%.3f, generated %.3f-%.3f: %.0f %% covered\n", name, k_lo, k_hi, g_lo, g_hi,
                100 * overlap / (k_hi - k_lo));
    EXPECT_GE(overlap, 0.5 * (k_hi - k_lo)) << name << ": KITTI " << k_lo << "-" << k_hi << ", generated " << g_lo
                                            << "-" << g_hi;
  }
}

}  // namespace
}  // namespace magicvo
