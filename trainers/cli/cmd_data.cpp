// `magicvo synth` (rendered sequences in the KITTI layout) and `magicvo data check`.
#include <fmt/format.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <filesystem>
#include <optional>

#include "core/error.hpp"
#include "datasets/kitti.hpp"
#include "datasets/layouts.hpp"
#include "datasets/preprocess.hpp"
#include "trainers/config.hpp"
#include "datasets/synth.hpp"
#include "trainers/cli/commands.hpp"

namespace magicvo::cli {

namespace {

struct SynthOptions {
  std::string out, sequence = "00", poses_file;
  size_t frames = 1000;
  uint64_t seed = 1;
  int width = 1241, height = 376, supersample = 0;
  bool force = false;
};

void synth(SynthOptions o) {
  // A number as every other command reads it (`7` is sequence 07, as in `--sequences 7`).
  if (!o.sequence.empty() && o.sequence.size() <= 6 && o.sequence.find_first_not_of("0123456789") == std::string::npos)
    o.sequence = parse_sequence_list(o.sequence).front();
  const std::filesystem::path existing = std::filesystem::path(o.out) / "sequences" / o.sequence;
  if (std::filesystem::exists(existing) && !o.force)
    fail("synth: {} exists: rendering sequence {} again would replace its frames and poses; pass --force to do so",
         existing.string(), o.sequence);
  const auto start = std::chrono::steady_clock::now();
  std::vector<Pose> poses;
  if (!o.poses_file.empty()) {
    poses = read_poses_file(o.poses_file);
    if (o.frames < poses.size()) poses.resize(o.frames);
  } else {
    poses = generate_car_trajectory({o.frames, o.seed, 10.0});
  }
  render_sequence(o.out, o.sequence, poses, {o.width, o.height, o.seed, o.supersample, 0});
  const double seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  const auto stats = trajectory_statistics(poses);
  fmt::print("rendered sequence {} to {}: {} frames of {}x{} in {:.1f} s ({:.1f} ms per frame)\n", o.sequence, o.out,
             poses.size(), o.width, o.height, seconds, 1e3 * seconds / poses.size());
  fmt::print("trajectory: {:.0f} m; speed mean {:.1f}, p95 {:.1f}, max {:.1f} m/s; stopped {:.0f}% of frames; "
             "|yaw rate| mean {:.1f}, p95 {:.1f} deg/s; turning (10+ deg/s) above 7 m/s {:.1f}%, "
             "(3+ deg/s) below 3 m/s {:.1f}%, (25+ deg/s) at 2-5 m/s {:.1f}%; yaw acceleration p95 {:.0f} deg/s^2; "
             "camera {:.2f} m ahead of the axle it turns about, its axis {:.2f} deg above the direction of travel; "
             "pitch {:.2f} deg per m/s^2 of acceleration, roll {:.2f} per m/s^2 of lateral acceleration\n",
             stats.length_m, stats.mean_speed, stats.p95_speed, stats.max_speed, 100 * stats.stopped_fraction,
             stats.mean_abs_yaw_rate, stats.p95_abs_yaw_rate, 100 * stats.fast_turning_fraction,
             100 * stats.slow_turning_fraction, 100 * stats.corner_fraction, stats.p95_yaw_acceleration,
             stats.camera_ahead_m, stats.pitch_against_travel, stats.pitch_per_acceleration,
             stats.roll_per_lateral_acceleration);
  const auto heights = camera_heights_above_road(poses);
  const auto [low, high] = std::minmax_element(heights.begin(), heights.end());
  fmt::print("camera height above the rendered road: {:.3f} to {:.3f} m\n", *low, *high);
}

// What a configuration's input does to a sequence's frames: the window kept, the scales, and the
// camera's intrinsics before and after where the sequence has them.
std::string resize_report(const KittiSequence& s, const FrameSize& size) {
  const ResizeGeometry g = resize_geometry(s.width, s.height, size);
  std::string text = fmt::format("  to the input {}x{} by {}: the window {}x{} at ({}, {}) of {}x{}, scaled {:.4g} x {:.4g}",
                                 size.width, size.height, name_of(size.resize), g.width, g.height, g.x, g.y, s.width,
                                 s.height, g.scale_x, g.scale_y);
  if (std::abs(g.scale_x / g.scale_y - 1) > 0.01)
    text += fmt::format(" (the aspect ratio changes by {:+.1f} %)", 100 * (g.scale_x / g.scale_y - 1));
  if (!s.projection.isZero()) {
    const Eigen::Matrix3d k = s.projection.leftCols<3>(), after = resized_intrinsics(k, g);
    text += fmt::format("\n  intrinsics fx fy cx cy {:.2f} {:.2f} {:.2f} {:.2f} -> {:.2f} {:.2f} {:.2f} {:.2f}", k(0, 0),
                        k(1, 1), k(0, 2), k(1, 2), after(0, 0), after(1, 1), after(0, 2), after(1, 2));
  }
  return text + "\n";
}

void data_check(const std::string& root, const std::string& sequences, bool decode, const std::string& layout_name,
                double max_time_difference, const std::string& config_path) {
  if (!std::filesystem::is_directory(root)) fail("{}: the dataset folder does not exist", root);
  SequenceSource source{parse_enum<DataLayout>(layout_name, "--layout"), "image_2", max_time_difference};
  std::optional<FrameSize> input;
  if (!config_path.empty()) {
    const Config config = load_config(config_path);
    input = frame_size(config);
    source.camera = config.data.camera;
  }
  std::vector<std::string> ids = sequences.empty() ? sequences_in(root) : parse_sequence_list(sequences);
  if (ids.empty()) fail("{}: no sequence in any layout (KITTI's sequences/XX, TUM's, EuRoC's or a plain folder)", root);
  fmt::print("{:<14} {:<6} {:>7} {:>11} {:>6} {:>12}\n", "seq", "layout", "frames", "image", "poses", "length (m)");
  for (const auto& id : ids) {
    const KittiSequence s = open_sequence(root, id, /*require_poses=*/false, source);
    if (decode) check_images(s);
    const DataLayout layout = source.layout == DataLayout::kAuto ? detect_layout(root, id) : source.layout;
    fmt::print("{:<14} {:<6} {:>7} {:>11} {:>6} {:>12}\n", id, name_of(layout), s.frames(),
               fmt::format("{}x{}", s.width, s.height), s.poses ? "yes" : "no",
               s.poses ? fmt::format("{:.1f}", trajectory_length(*s.poses)) : "-");
    if (input) fmt::print("{}", resize_report(s, *input));
  }
  fmt::print("{} sequence(s) OK{}\n", ids.size(), decode ? ", every image decoded" : "");
}

}  // namespace

void add_data_commands(CLI::App& app) {
  auto* synth_command = app.add_subcommand("synth", "Render a sequence in the KITTI layout along a car trajectory");
  auto synth_options = std::make_shared<SynthOptions>();
  synth_command->add_option("--out,-o", synth_options->out, "dataset folder (sequences/ and poses/ go here)")->required();
  synth_command->add_option("--sequence,-s", synth_options->sequence, "sequence id, e.g. 00");
  synth_command->add_option("--frames,-n", synth_options->frames, "frames (at 10 Hz)")->check(CLI::Range(2, 100000));
  synth_command->add_option("--seed", synth_options->seed, "trajectory and scene seed");
  synth_command->add_flag("--force", synth_options->force, "replace the sequence if it exists");
  synth_command->add_option("--poses", synth_options->poses_file,
                            "render along this KITTI poses file instead of a generated trajectory (first --frames)")
      ->check(CLI::ExistingFile);
  synth_command->add_option("--width", synth_options->width, "image width (KITTI: 1241)")->check(CLI::Range(8, 8192));
  synth_command->add_option("--height", synth_options->height, "image height (KITTI: 376)")->check(CLI::Range(8, 8192));
  synth_command->add_option("--supersample", synth_options->supersample, "rays per pixel per axis (0: 2 up to 640x192, else 1)")
      ->check(CLI::Range(0, 4));
  synth_command->callback([synth_options] { synth(*synth_options); });

  auto* data = app.add_subcommand("data", "Dataset tools");
  data->require_subcommand(1);
  auto* check = data->add_subcommand("check", "Validate a dataset folder (KITTI, TUM, EuRoC or plain layout)");
  struct CheckOptions {
    std::string root, sequences, layout = "auto", config;
    double max_time_difference = 0.02;
    bool quick = false;
  };
  auto check_options = std::make_shared<CheckOptions>();
  check->add_option("--data", check_options->root, "dataset folder")->required();
  check->add_option("--sequences", check_options->sequences, "e.g. 00,02,04 or 0-10 (default: every sequence folder)");
  check->add_flag("--quick", check_options->quick, "check the layout without decoding every image");
  check->add_option("--layout", check_options->layout, "the sequences' layout: " + enum_choices<DataLayout>());
  check->add_option("--max-time-difference", check_options->max_time_difference,
                    "TUM, EuRoC: the most a frame's and its pose's times may differ, s (data.max_time_difference)")
      ->check(positive());
  check->add_option("--config", check_options->config,
                    "also say what this configuration's input (model.input_*, data.resize) does to each sequence")
      ->check(CLI::ExistingFile);
  check->callback([check_options] {
    data_check(check_options->root, check_options->sequences, !check_options->quick, check_options->layout,
               check_options->max_time_difference, check_options->config);
  });
}

}  // namespace magicvo::cli
