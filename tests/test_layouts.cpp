// The dataset layouts beside KITTI's (datasets/layouts.hpp): rendered sequences converted into
// TUM's, EuRoC's and a plain folder's layout give the KITTI layout's frames, poses and times, train
// to the same weights and evaluate to the same figures; associate.py's matching by hand; bad files
// named.
#include <gtest/gtest.h>

#include <Eigen/Geometry>
#include <filesystem>
#include <fstream>

#include <fmt/format.h>
#include <nlohmann/json.hpp>

#include "core/error.hpp"
#include "datasets/kitti.hpp"
#include "datasets/layouts.hpp"
#include "datasets/synth.hpp"
#include "test_support.hpp"
#include "trainer_support.hpp"

namespace magicvo {
namespace {

namespace fs = std::filesystem;

// Numbers as the converters below write them: 17 significant digits, so that a pose read back
// through a quaternion differs from the KITTI layout's by rounding of double arithmetic only.
std::string exact(double value) { return fmt::format("{:.17g}", value); }

Eigen::Quaterniond quaternion_of(const Pose& pose) {
  return Eigen::Quaterniond(Eigen::Matrix3d(pose.topLeftCorner<3, 3>())).normalized();
}

// The reference: the trainer tests' sequences 00 and 01, and a sequence 02 long enough for KITTI's
// segments, with their rotations made exactly orthonormal and every pose written in 17 digits (a
// quaternion describes a rotation, not the 10-digit matrix that is a little off one).
const fs::path& reference_root() {
  static const fs::path root = [] {
    const fs::path r = scratch("layouts-kitti");
    fs::copy(dataset(), r, fs::copy_options::recursive);
    render_sequence(r.string(), "02", generate_car_trajectory({220, 5, 10.0}), {128, 64, 5, 1, 0});
    for (const char* id : {"00", "01", "02"}) {
      const fs::path file = r / "poses" / (std::string(id) + ".txt");
      auto poses = read_poses_file(file.string());
      std::ofstream out(file);
      for (auto& pose : poses) {
        pose = testing::orthonormalized(pose);
        for (int i = 0; i < 12; ++i) out << exact(pose(i / 4, i % 4)) << (i == 11 ? '\n' : ' ');
      }
    }
    return r;
  }();
  return root;
}

const KittiSequence& reference(const std::string& id) {
  static std::map<std::string, KittiSequence> opened;
  if (!opened.count(id)) opened[id] = open_sequence(reference_root().string(), id, true);
  return opened[id];
}

// TUM RGB-D: rgb/<time>.png listed in rgb.txt; groundtruth.txt stamped 4 ms after each frame, with a
// decoy pose half-way between frames that associate.py's 20 ms must not reach.
fs::path to_tum(const std::string& name) {
  const fs::path root = scratch(name);
  for (const char* id : {"00", "01", "02"}) {
    const KittiSequence& s = reference(id);
    const fs::path folder = root / id;
    fs::create_directories(folder / "rgb");
    std::ofstream list(folder / "rgb.txt"), truth(folder / "groundtruth.txt");
    list << "# color images\n# file: 'rgbd_dataset_converted'\n# timestamp filename\n";
    truth << "# ground truth trajectory\n# timestamp tx ty tz qx qy qz qw\n";
    for (size_t i = 0; i < s.frames(); ++i) {
      const double time = 1305031102.0 + s.times[i];
      const std::string file = fmt::format("rgb/{:.6f}.png", time);
      fs::copy_file(s.images[i], folder / file);
      list << fmt::format("{:.6f} {}\n", time, file);
      const Pose& pose = (*s.poses)[i];
      const auto q = quaternion_of(pose);
      truth << fmt::format("{:.6f} {} {} {} {} {} {} {}\n", time + 0.004, exact(pose(0, 3)), exact(pose(1, 3)),
                           exact(pose(2, 3)), exact(q.x()), exact(q.y()), exact(q.z()), exact(q.w()));
      truth << fmt::format("{:.6f} 9 9 9 0 0 0 1\n", time + 0.05);
    }
  }
  return root;
}

// EuRoC MAV: mav0/cam0/data/<ns>.png listed in data.csv, the camera 10 cm beside the body and
// turned (sensor.yaml's T_BS), and the body's ground truth 1 ms after each frame, q as w x y z,
// with velocities and biases after it.
const Pose& camera_in_body() {
  static const Pose pose = [] {
    Pose p = Pose::Identity();
    p.topLeftCorner<3, 3>() = Eigen::AngleAxisd(0.3, Eigen::Vector3d(0.2, 1, -0.4).normalized()).toRotationMatrix();
    p.topRightCorner<3, 1>() = Eigen::Vector3d(-0.02, 0.1, 0.05);
    return p;
  }();
  return pose;
}

fs::path to_euroc(const std::string& name) {
  const fs::path root = scratch(name);
  for (const char* id : {"00", "01", "02"}) {
    const KittiSequence& s = reference(id);
    const fs::path mav = root / id / "mav0";
    fs::create_directories(mav / "cam0" / "data");
    fs::create_directories(mav / "state_groundtruth_estimate0");
    std::ofstream list(mav / "cam0" / "data.csv"), truth(mav / "state_groundtruth_estimate0" / "data.csv");
    std::ofstream yaml(mav / "cam0" / "sensor.yaml");
    yaml << "sensor_type: camera\ncomment: VI-Sensor cam0 (MT9M034)\nT_BS:\n  cols: 4\n  rows: 4\n  data: [";
    for (int i = 0; i < 16; ++i) yaml << exact(camera_in_body()(i / 4, i % 4)) << (i == 15 ? "]\n" : ", ");
    yaml << "rate_hz: 20\nresolution: [128, 64]\ncamera_model: pinhole\n";
    list << "#timestamp [ns],filename\r\n";
    truth << "#timestamp, p_RS_R_x [m], p_RS_R_y [m], p_RS_R_z [m], q_RS_w [], q_RS_x [], q_RS_y [], q_RS_z [], "
             "v_RS_R_x [m s^-1], v_RS_R_y [m s^-1], v_RS_R_z [m s^-1], b_w_RS_S_x [rad s^-1], b_w_RS_S_y [rad s^-1], "
             "b_w_RS_S_z [rad s^-1], b_a_RS_S_x [m s^-2], b_a_RS_S_y [m s^-2], b_a_RS_S_z [m s^-2]\n";
    for (size_t i = 0; i < s.frames(); ++i) {
      const uint64_t ns = 1403636579763555584ull + uint64_t(std::llround(s.times[i] * 1e9));
      fs::copy_file(s.images[i], mav / "cam0" / "data" / fmt::format("{}.png", ns));
      list << fmt::format("{},{}.png\r\n", ns, ns);
      const Pose body = (*s.poses)[i] * camera_in_body().inverse();
      const auto q = quaternion_of(body);
      truth << fmt::format("{},{},{},{},{},{},{},{},0,0,0,0,0,0,0,0,0\n", ns + 1000000, exact(body(0, 3)),
                           exact(body(1, 3)), exact(body(2, 3)), exact(q.w()), exact(q.x()), exact(q.y()), exact(q.z()));
    }
  }
  return root;
}

// A plain folder: images/frame_<i>.png (natural order puts frame_2 before frame_10), the KITTI
// layout's poses file as it is, and times.txt.
fs::path to_plain(const std::string& name) {
  const fs::path root = scratch(name);
  for (const char* id : {"00", "01", "02"}) {
    const KittiSequence& s = reference(id);
    fs::create_directories(root / id / "images");
    for (size_t i = 0; i < s.frames(); ++i)
      fs::copy_file(s.images[i], root / id / "images" / fmt::format("frame_{}.png", i));
    fs::copy_file(reference_root() / "poses" / (std::string(id) + ".txt"), root / id / "poses.txt");
    fs::copy_file(reference_root() / "sequences" / id / "times.txt", root / id / "times.txt");
  }
  return root;
}

// Poses that went through a quaternion in 17 digits: rounding of double arithmetic, 1e-15 of the
// rotation's entries and of the positions (at most 1e3 m here: 1e-12 m), far below 1e-9.
void expect_same_sequence(const KittiSequence& converted, const KittiSequence& kitti, const std::string& layout) {
  ASSERT_EQ(converted.frames(), kitti.frames()) << layout << " " << kitti.id;
  ASSERT_TRUE(converted.poses) << layout;
  for (size_t i = 0; i < kitti.frames(); ++i) {
    EXPECT_EQ(read_file(converted.images[i]), read_file(kitti.images[i])) << layout << " frame " << i;
    EXPECT_LT(((*converted.poses)[i] - (*kitti.poses)[i]).cwiseAbs().maxCoeff(), 1e-9) << layout << " pose " << i;
  }
  EXPECT_EQ(converted.width, kitti.width);
  EXPECT_EQ(converted.height, kitti.height);
}

TEST(Layouts, EachGivesTheKittiLayoutsFramesPosesAndTimes) {
  const fs::path tum = to_tum("layouts-tum"), euroc = to_euroc("layouts-euroc"), plain = to_plain("layouts-plain");
  for (const char* id : {"00", "01", "02"}) {
    const KittiSequence& kitti = reference(id);
    EXPECT_EQ(detect_layout(tum.string(), id), DataLayout::kTum);
    EXPECT_EQ(detect_layout(euroc.string(), id), DataLayout::kEuroc);
    EXPECT_EQ(detect_layout(plain.string(), id), DataLayout::kPlain);
    EXPECT_EQ(detect_layout(reference_root().string(), id), DataLayout::kKitti);
    const KittiSequence from_tum = open_sequence(tum.string(), id, true);
    expect_same_sequence(from_tum, kitti, "tum");
    const KittiSequence from_euroc = open_sequence(euroc.string(), id, true);
    expect_same_sequence(from_euroc, kitti, "euroc");
    const KittiSequence from_plain = open_sequence(plain.string(), id, true);
    expect_same_sequence(from_plain, kitti, "plain");
    for (size_t i = 0; i < kitti.frames(); ++i) {
      EXPECT_NEAR(from_tum.times[i], 1305031102.0 + kitti.times[i], 1e-6);  // TUM's 6 decimals
      EXPECT_NEAR(from_euroc.times[i] - from_euroc.times[0], kitti.times[i] - kitti.times[0], 1e-6);
      EXPECT_EQ(from_plain.times[i], kitti.times[i]);
    }
    EXPECT_EQ(*from_plain.poses, *kitti.poses);  // the same file: the same bits
  }
  EXPECT_EQ(sequences_in(tum.string()), (std::vector<std::string>{"00", "01", "02"}));
}

// Training and eval on each layout: the KITTI layout's windows, weights and figures. The plain
// layout reads the KITTI layout's own poses file, so its run is the same bits; TUM's and EuRoC's
// poses differ by ~1e-15 (above), which moves a float target by at most one rounding: weights
// within 1e-6 after two steps, t_rel within 1e-9 %.
TEST(Layouts, EachTrainsAndEvaluatesAsTheKittiLayoutDoes) {
  const std::pair<std::string, fs::path> layouts[] = {{"kitti", reference_root()},
                                                      {"tum", to_tum("layouts-tum-run")},
                                                      {"euroc", to_euroc("layouts-euroc-run")},
                                                      {"plain", to_plain("layouts-plain-run")}};
  const fs::path out = scratch("layouts-runs");
  std::map<std::string, std::map<std::string, std::vector<double>>> weights;
  std::map<std::string, nlohmann::json> results;
  for (const auto& [layout, root] : layouts) {
    int status = 0;
    const fs::path run = out / layout;
    std::string output = cli(fmt::format("train --config {} --data {} --out {} --max-steps 2 --quiet", kTinyConfig,
                                         root.string(), run.string()), &status);
    ASSERT_EQ(status, 0) << layout << ":\n" << output;
    weights[layout] = contents((run / "last.h5").string());
    // Every layout's run is scored by the KITTI layout's checkpoint, so that eval differs by the data only.
    output = cli(fmt::format("eval --checkpoint {} --data {} --sequences 02 --out {}",
                             (out / "kitti" / "last.h5").string(), root.string(), (run / "eval").string()), &status);
    ASSERT_EQ(status, 0) << layout << ":\n" << output;
    std::ifstream in(run / "eval" / "results.json");
    results[layout] = nlohmann::json::parse(std::string(std::istreambuf_iterator<char>(in), {}));
  }
  const auto& kitti = results["kitti"]["sequences"][0]["model"];
  ASSERT_GT(kitti["segments"].get<int>(), 0) << "sequence 02 must reach KITTI's 100 m segments";
  for (const auto& [layout, root] : layouts) {
    const auto& scored = results[layout]["sequences"][0]["model"];
    EXPECT_EQ(scored["segments"], kitti["segments"]) << layout;
    EXPECT_NEAR(scored["t_rel_percent"].get<double>(), kitti["t_rel_percent"].get<double>(), 1e-9) << layout;
    EXPECT_NEAR(scored["r_rel_deg_per_100m"].get<double>(), kitti["r_rel_deg_per_100m"].get<double>(), 1e-9) << layout;
    EXPECT_NEAR(scored["ate_m"].get<double>(), kitti["ate_m"].get<double>(), 1e-9) << layout;
    for (const auto& [name, values] : weights["kitti"]) {
      if (name.rfind("/model", 0) != 0) continue;
      const auto& other = weights[layout].at(name);
      ASSERT_EQ(other.size(), values.size()) << layout << " " << name;
      double worst = 0;
      for (size_t i = 0; i < values.size(); ++i) worst = std::max(worst, std::abs(other[i] - values[i]));
      if (layout == "plain") {
        EXPECT_EQ(worst, 0.0) << name;
      } else {
        EXPECT_LE(worst, 1e-6) << layout << " " << name;
      }
    }
  }
  // data check finds each layout and says which.
  int status = 0;
  const std::string output = cli(fmt::format("data check --data {}", layouts[2].second.string()), &status);
  EXPECT_EQ(status, 0) << output;
  EXPECT_NE(output.find("euroc"), std::string::npos) << output;
}

// data check --config says what the configuration's input does to each sequence: a 64x64 crop of
// the 128x64 frames keeps columns 32..95 at scale 1, so cx moves by 32 pixels and fx stays; such a
// run trains.
TEST(Layouts, DataCheckSaysWhatTheInputDoesToEachSequence) {
  const fs::path out = scratch("layouts-resize");
  const std::string config = config_with(out, "crop", {{"model.input_width", "64"}, {"data.resize", "crop"}});
  int status = 0;
  const std::string output =
      cli(fmt::format("data check --data {} --sequences 00 --config {}", dataset(), config), &status);
  ASSERT_EQ(status, 0) << output;
  EXPECT_NE(output.find("to the input 64x64 by crop: the window 64x64 at (32, 0) of 128x64, scaled 1 x 1"),
            std::string::npos)
      << output;
  const auto p = open_sequence(dataset(), "00", true).projection;
  EXPECT_NE(output.find(fmt::format("{:.2f} {:.2f} {:.2f} {:.2f} -> {:.2f} {:.2f} {:.2f} {:.2f}", p(0, 0), p(1, 1),
                                    p(0, 2), p(1, 2), p(0, 0), p(1, 1), p(0, 2) - 32, p(1, 2))),
            std::string::npos)
      << output;
  const std::string stretched = cli(fmt::format("data check --data {} --sequences 00 --config {}", dataset(),
                                                config_with(out, "stretch", {{"model.input_width", "64"}})),
                                    &status);
  EXPECT_NE(stretched.find("the aspect ratio changes by -50.0 %"), std::string::npos) << stretched;
  const TrainResult run = train((out / "run").string(), 1, "", config);
  EXPECT_TRUE(fs::exists(run.last_checkpoint));
}

// associate.py's rule: pairs closer than the limit (strictly), the closest first, each time once.
TEST(Layouts, TimesAreAssociatedAsAssociatePyDoes) {
  using Pairs = std::vector<std::pair<size_t, size_t>>;
  // Nearest-per-frame would give both frames stamp 0; associate.py gives it to the closer (a tie
  // to the earlier frame) and frame 1 then has none within 20 ms.
  EXPECT_EQ(associate_times({1.000, 1.012}, {1.005, 1.05}, 0.02), (Pairs{{0, 0}}));
  EXPECT_EQ(associate_times({1.000, 1.010}, {1.005}, 0.02), (Pairs{{0, 0}}));
  EXPECT_EQ(associate_times({0.0, 1.0}, {0.015, 0.5, 0.99}, 0.02), (Pairs{{0, 0}, {1, 2}}));
  EXPECT_EQ(associate_times({0.0}, {0.02}, 0.02), (Pairs{}));  // |a - b| < max_difference
  EXPECT_EQ(associate_times({0.0, 0.1, 0.2}, {0.101, 0.199, 0.201}, 0.02), (Pairs{{1, 0}, {2, 1}}));
}

TEST(Layouts, BadFilesAreNamed) {
  const fs::path tum = to_tum("layouts-bad-tum");
  std::ofstream(tum / "00" / "rgb.txt", std::ios::app) << "1305031999.0 rgb/x.png extra\n";
  const std::string bad_list = testing::error_of([&] { open_sequence(tum.string(), "00", true); });
  EXPECT_NE(bad_list.find("rgb.txt:"), std::string::npos) << bad_list;
  EXPECT_NE(bad_list.find("3 fields"), std::string::npos) << bad_list;
  // Ground truth 1 s away from every frame: nothing associates, and the limit is named.
  const fs::path far = to_tum("layouts-far-tum");
  std::ofstream(far / "00" / "groundtruth.txt") << "1.0 0 0 0 0 0 0 1\n2.0 0 0 0 0 0 0 1\n";
  const std::string none = testing::error_of([&] { open_sequence(far.string(), "00", true); });
  EXPECT_NE(none.find("data.max_time_difference"), std::string::npos) << none;
  const fs::path euroc = to_euroc("layouts-bad-euroc");
  std::ofstream(euroc / "00" / "mav0" / "cam0" / "sensor.yaml") << "sensor_type: camera\n";
  const std::string no_extrinsics = testing::error_of([&] { open_sequence(euroc.string(), "00", true); });
  EXPECT_NE(no_extrinsics.find("sensor.yaml: T_BS.data"), std::string::npos) << no_extrinsics;
  const std::string nowhere = testing::error_of([&] { open_sequence(euroc.string(), "77", true); });
  for (const char* looked : {"sequences/77", "77/rgb.txt", "77/mav0/cam0/data.csv", "77/images"})
    EXPECT_NE(nowhere.find(looked), std::string::npos) << nowhere;
  // A forced layout that the folder is not in.
  const std::string forced = testing::error_of([&] { open_sequence(euroc.string(), "00", true, {DataLayout::kTum}); });
  EXPECT_NE(forced.find("rgb.txt"), std::string::npos) << forced;
}

}  // namespace
}  // namespace magicvo
