#include "datasets/layouts.hpp"

#include <fmt/format.h>
#include <opencv2/imgcodecs.hpp>
#include <yaml-cpp/yaml.h>

#include <Eigen/Geometry>
#include <algorithm>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <tuple>

#include "core/error.hpp"
#include "datasets/footage.hpp"
#include "datasets/tum.hpp"
#include "io/input_file.hpp"

namespace magicvo {

namespace fs = std::filesystem;

namespace {

fs::path tum_folder(const std::string& root, const std::string& id) { return fs::path(root) / id; }
fs::path euroc_folder(const std::string& root, const std::string& id) { return fs::path(root) / id / "mav0"; }

bool is_kitti(const std::string& root, const std::string& id) {
  return fs::is_directory(fs::path(root) / "sequences" / id);
}
bool is_tum(const std::string& root, const std::string& id) { return fs::exists(tum_folder(root, id) / "rgb.txt"); }
bool is_euroc(const std::string& root, const std::string& id) {
  return fs::exists(euroc_folder(root, id) / "cam0" / "data.csv");
}
bool is_plain(const std::string& root, const std::string& id) {
  return fs::is_directory(fs::path(root) / id / "images");
}

// The lines of a text file that hold data: not empty, not a '#' comment; with their numbers.
std::vector<std::pair<size_t, std::string>> data_lines(const std::string& path, const std::string& what) {
  check_regular_input(path, what);
  std::ifstream file(path);
  if (!file) fail_as<DataError>("{} {}: cannot read it", what, path);
  std::vector<std::pair<size_t, std::string>> lines;
  std::string line;
  for (size_t number = 1; std::getline(file, line); ++number) {
    if (!line.empty() && line.back() == '\r') line.pop_back();  // EuRoC's files end lines with CR LF
    const size_t first = line.find_first_not_of(" \t");
    if (first == std::string::npos || line[first] == '#') continue;
    lines.emplace_back(number, line);
  }
  return lines;
}

// Frames and their times, in order; the times must increase.
struct TimedFrames {
  std::vector<double> times;
  std::vector<std::string> images;
};

void check_increasing(const std::vector<double>& times, size_t at, const std::string& path, size_t line) {
  if (at > 0 && !(times[at] > times[at - 1]))
    fail_as<DataError>("{}:{}: time {} does not follow the one before ({}): times must increase", path, line, times[at],
         times[at - 1]);
}

TimedFrames read_tum_frames(const fs::path& folder) {
  const std::string path = (folder / "rgb.txt").string();
  TimedFrames frames;
  for (const auto& [number, line] : data_lines(path, "TUM frame list")) {
    const auto tokens = tokens_of(line);
    if (tokens.size() != 2) fail_as<DataError>("{}:{}: {} fields; a frame is 'time file'", path, number, tokens.size());
    frames.times.push_back(parse_number(tokens[0], path, number, 1));
    check_increasing(frames.times, frames.times.size() - 1, path, number);
    frames.images.push_back((folder / tokens[1]).string());
  }
  return frames;
}

// EuRoC's CSV: fields separated by commas (and spaces after them).
std::vector<std::string> csv_fields(const std::string& line) {
  std::vector<std::string> fields;
  std::string field;
  for (char c : line + ",") {
    if (c == ',') {
      fields.push_back(field);
      field.clear();
    } else if (c != ' ' && c != '\t') {
      field += c;
    }
  }
  return fields;
}

TimedFrames read_euroc_frames(const fs::path& camera) {
  const std::string path = (camera / "data.csv").string();
  TimedFrames frames;
  for (const auto& [number, line] : data_lines(path, "EuRoC frame list")) {
    const auto fields = csv_fields(line);
    if (fields.size() != 2) fail_as<DataError>("{}:{}: {} fields; a frame is 'timestamp [ns],filename'", path, number, fields.size());
    frames.times.push_back(parse_number(fields[0], path, number, 1) * 1e-9);
    check_increasing(frames.times, frames.times.size() - 1, path, number);
    frames.images.push_back((camera / "data" / fields[1]).string());
  }
  return frames;
}

// The camera's pose in the body frame (sensor.yaml's T_BS, row-major 4x4).
Pose read_euroc_extrinsics(const std::string& path) {
  check_regular_input(path, "EuRoC camera description");
  YAML::Node node;
  try {
    node = YAML::LoadFile(path);
  } catch (const YAML::Exception& error) {
    fail_as<DataError>("{}:{}: {}", path, error.mark.line + 1, error.msg);
  }
  const YAML::Node data = node["T_BS"] ? node["T_BS"]["data"] : YAML::Node();
  if (!data || !data.IsSequence() || data.size() != 16)
    fail_as<DataError>("{}: T_BS.data must hold the 16 numbers of the camera's 4x4 pose in the body frame", path);
  Pose pose;
  for (size_t i = 0; i < 16; ++i) {
    try {
      pose(i / 4, i % 4) = data[i].as<double>();
    } catch (const YAML::Exception&) {
      fail_as<DataError>("{}: T_BS.data[{}] is not a number", path, i);
    }
  }
  const Eigen::Matrix3d r = pose.topLeftCorner<3, 3>();
  if ((r * r.transpose() - Eigen::Matrix3d::Identity()).cwiseAbs().maxCoeff() > 1e-3 || r.determinant() < 0 ||
      (pose.row(3) - Eigen::RowVector4d(0, 0, 0, 1)).cwiseAbs().maxCoeff() > 1e-9)
    fail_as<DataError>("{}: T_BS is not a rigid transform (rotation and translation over a last row 0 0 0 1)", path);
  return pose;
}

TimedPoses read_euroc_ground_truth(const std::string& path) {
  TimedPoses out;
  for (const auto& [number, line] : data_lines(path, "EuRoC ground truth")) {
    const auto fields = csv_fields(line);
    // timestamp, p_RS_R x y z, q_RS w x y z, then velocity and biases.
    if (fields.size() < 8)
      fail_as<DataError>("{}:{}: {} fields; EuRoC's ground truth starts 'timestamp, p x y z, q w x y z'", path, number, fields.size());
    double v[8];
    for (size_t i = 0; i < 8; ++i) v[i] = parse_number(fields[i], path, number, i + 1);
    const Eigen::Quaterniond q(v[4], v[5], v[6], v[7]);
    if (std::abs(q.norm() - 1) > 1e-3)
      fail_as<DataError>("{}:{}: the quaternion (w x y z) has length {:.4g}, not 1", path, number, q.norm());
    Pose pose = Pose::Identity();
    pose.topLeftCorner<3, 3>() = q.normalized().toRotationMatrix();
    pose.topRightCorner<3, 1>() = Eigen::Vector3d(v[1], v[2], v[3]);
    out.times.push_back(v[0] * 1e-9);
    check_increasing(out.times, out.times.size() - 1, path, number);
    out.poses.push_back(pose);
  }
  if (out.poses.empty()) fail_as<DataError>("{}: no poses in the file", path);
  return out;
}

// The frames with a ground-truth pose, by associate.py's matching; throws when none or one is left.
void attach_associated_poses(KittiSequence& s, const TimedFrames& frames, const TimedPoses& truth,
                             double max_difference, const std::string& frames_file, const std::string& truth_file) {
  const auto pairs = associate_times(frames.times, truth.times, max_difference);
  if (pairs.size() < 2)
    fail_as<DataError>("{} and {}: {} frame(s) have a ground-truth pose within {} s; a sequence needs two (data.max_time_difference "
         "sets the limit)",
         frames_file, truth_file, pairs.size(), max_difference);
  std::vector<Pose> poses;
  for (const auto& [frame, pose] : pairs) {
    s.images.push_back(frames.images[frame]);
    s.times.push_back(frames.times[frame]);
    poses.push_back(truth.poses[pose]);
  }
  s.poses = std::move(poses);
}

void finish(KittiSequence& s) {
  if (s.images.size() < 2) fail_as<DataError>("{}: {} frame(s); a sequence needs at least two", s.directory, s.images.size());
  for (const auto& image : s.images)
    if (!fs::is_regular_file(image)) fail_as<DataError>("{}: missing (a frame of sequence {})", image, s.id);
  const cv::Mat first = cv::imread(s.images[0], cv::IMREAD_UNCHANGED);
  if (first.empty()) fail_as<DataError>("{}: cannot decode the image", s.images[0]);
  s.width = first.cols;
  s.height = first.rows;
}

KittiSequence open_tum(const std::string& root, const std::string& id, bool require_poses, double max_difference) {
  const fs::path folder = tum_folder(root, id);
  KittiSequence s;
  s.id = id;
  s.directory = folder.string();
  s.camera = "rgb";
  const TimedFrames frames = read_tum_frames(folder);
  const std::string truth = (folder / "groundtruth.txt").string();
  s.files = {{"frame list", (folder / "rgb.txt").string()}, {"ground truth", truth}};
  if (fs::exists(truth)) {
    attach_associated_poses(s, frames, read_tum_file(truth), max_difference, (folder / "rgb.txt").string(), truth);
  } else {
    if (require_poses) fail_as<DataError>("{}: missing: sequence {} has no ground-truth poses", truth, id);
    s.images = frames.images, s.times = frames.times;
  }
  finish(s);
  return s;
}

KittiSequence open_euroc(const std::string& root, const std::string& id, bool require_poses, double max_difference) {
  const fs::path folder = euroc_folder(root, id), camera = folder / "cam0";
  KittiSequence s;
  s.id = id;
  s.directory = (fs::path(root) / id).string();
  s.camera = "cam0";
  const TimedFrames frames = read_euroc_frames(camera);
  const std::string truth = (folder / "state_groundtruth_estimate0" / "data.csv").string();
  s.files = {{"frame list", (camera / "data.csv").string()},
             {"camera description", (camera / "sensor.yaml").string()},
             {"ground truth", truth}};
  if (fs::exists(truth)) {
    const Pose body_to_camera = read_euroc_extrinsics((camera / "sensor.yaml").string());
    TimedPoses body = read_euroc_ground_truth(truth);
    for (auto& pose : body.poses) pose = pose * body_to_camera;  // T_WC = T_WB T_BC
    attach_associated_poses(s, frames, body, max_difference, (camera / "data.csv").string(), truth);
  } else {
    if (require_poses) fail_as<DataError>("{}: missing: sequence {} has no ground-truth poses", truth, id);
    s.images = frames.images, s.times = frames.times;
  }
  finish(s);
  return s;
}

KittiSequence open_plain(const std::string& root, const std::string& id, bool require_poses) {
  const fs::path folder = fs::path(root) / id;
  KittiSequence s;
  s.id = id;
  s.directory = folder.string();
  s.camera = "images";
  s.images = image_files_in((folder / "images").string());
  const std::string poses = (folder / "poses.txt").string(), times = (folder / "times.txt").string();
  s.files = {{"ground truth", poses}, {"times", times}};
  if (fs::exists(poses)) {
    const auto lines = data_lines(poses, "poses file");
    const size_t fields = lines.empty() ? 0 : tokens_of(lines.front().second).size();
    if (fields == 8) {
      TimedPoses timed = read_tum_file(poses);
      s.poses = std::move(timed.poses);
      s.times = std::move(timed.times);
    } else {
      s.poses = read_poses_file(poses);  // names the file and line of a wrong count of fields
    }
    if (s.poses->size() != s.images.size())
      fail_as<DataError>("{}: {} poses for {} images in {} (one pose per image is needed)", poses, s.poses->size(), s.images.size(),
           (folder / "images").string());
  } else if (require_poses) {
    fail_as<DataError>("{}: missing: sequence {} has no ground-truth poses", poses, id);
  }
  if (fs::exists(times)) {
    s.times = read_times_file(times);
    if (s.times.size() != s.images.size()) fail_as<DataError>("{}: {} times for {} images", times, s.times.size(), s.images.size());
  } else if (s.times.empty()) {
    s.times = times_from_names(s.images);
  }
  finish(s);
  return s;
}

}  // namespace

DataLayout detect_layout(const std::string& root, const std::string& id) {
  if (is_kitti(root, id)) return DataLayout::kKitti;
  if (is_tum(root, id)) return DataLayout::kTum;
  if (is_euroc(root, id)) return DataLayout::kEuroc;
  if (is_plain(root, id)) return DataLayout::kPlain;
  fail_as<DataError>("sequence {} is in no layout under {}: looked for {} (KITTI), {} (TUM), {} (EuRoC) and {} (a plain folder)", id,
       root, (fs::path(root) / "sequences" / id).string(), (tum_folder(root, id) / "rgb.txt").string(),
       (euroc_folder(root, id) / "cam0" / "data.csv").string(), (fs::path(root) / id / "images").string());
}

KittiSequence open_sequence(const std::string& root, const std::string& id, bool require_poses,
                            const SequenceSource& source) {
  return as_error_kind<DataError>([&] {  // the file readers below raise plain errors
    check_sequence_id(id);
    const DataLayout layout = source.layout == DataLayout::kAuto ? detect_layout(root, id) : source.layout;
    switch (layout) {
      case DataLayout::kTum:
        return open_tum(root, id, require_poses, source.max_time_difference);
      case DataLayout::kEuroc:
        return open_euroc(root, id, require_poses, source.max_time_difference);
      case DataLayout::kPlain:
        return open_plain(root, id, require_poses);
      case DataLayout::kKitti:
      case DataLayout::kAuto:
        break;
    }
    return open_kitti_sequence(root, id, require_poses, source.camera);
  });
}

std::vector<std::string> sequences_in(const std::string& root) {
  std::vector<std::string> ids;
  const fs::path kitti = fs::path(root) / "sequences";
  if (fs::is_directory(kitti))
    for (const auto& entry : fs::directory_iterator(kitti))
      if (entry.is_directory()) ids.push_back(entry.path().filename().string());
  for (const auto& entry : fs::directory_iterator(root)) {
    const std::string id = entry.path().filename().string();
    if (entry.is_directory() && id != "sequences" && id != "poses" &&
        (is_tum(root, id) || is_euroc(root, id) || is_plain(root, id)))
      ids.push_back(id);
  }
  std::sort(ids.begin(), ids.end());
  return ids;
}

std::vector<std::pair<size_t, size_t>> associate_times(const std::vector<double>& first,
                                                       const std::vector<double>& second, double max_difference) {
  // Every candidate pair: both lists increase, so those of first[i] lie in one run of second.
  std::vector<std::tuple<double, size_t, size_t>> candidates;
  size_t from = 0;
  for (size_t i = 0; i < first.size(); ++i) {
    while (from < second.size() && second[from] <= first[i] - max_difference) ++from;
    for (size_t j = from; j < second.size() && second[j] < first[i] + max_difference; ++j)
      if (std::abs(first[i] - second[j]) < max_difference) candidates.emplace_back(std::abs(first[i] - second[j]), i, j);
  }
  // associate.py sorts (difference, a, b) tuples: ties go to the earlier times.
  std::sort(candidates.begin(), candidates.end());
  std::vector<bool> first_used(first.size(), false), second_used(second.size(), false);
  std::vector<std::pair<size_t, size_t>> pairs;
  for (const auto& [difference, i, j] : candidates) {
    if (first_used[i] || second_used[j]) continue;
    first_used[i] = second_used[j] = true;
    pairs.emplace_back(i, j);
  }
  std::sort(pairs.begin(), pairs.end());
  return pairs;
}

}  // namespace magicvo
