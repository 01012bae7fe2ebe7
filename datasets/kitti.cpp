#include "datasets/kitti.hpp"

#include <opencv2/imgcodecs.hpp>

#include <algorithm>
#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <sstream>

#include "core/error.hpp"
#include "io/input_file.hpp"
#include "io/output_file.hpp"

namespace magicvo {

namespace fs = std::filesystem;


std::vector<Pose> read_poses_file(const std::string& path, size_t expected) {
  return as_error_kind<DataError>([&] {  // the file readers below raise plain errors
    check_regular_input(path, "poses file");
    std::ifstream file(path);
    if (!file) fail_as<DataError>("{}: cannot open the poses file", path);
    std::vector<Pose> poses;
    std::string line;
    size_t number = 0;
    while (std::getline(file, line)) {
      ++number;
      const auto tokens = tokens_of(line);
      if (tokens.empty()) {
        // Only trailing blank lines are allowed.
        std::string rest;
        while (std::getline(file, rest))
          if (!tokens_of(rest).empty()) fail_as<DataError>("{}:{}: empty line inside the poses", path, number);
        break;
      }
      if (tokens.size() != 12) fail_as<DataError>("{}:{}: {} fields, a pose has 12 (a row-major 3x4 matrix)", path, number, tokens.size());
      Pose pose = Pose::Identity();
      for (size_t i = 0; i < 12; ++i) pose(i / 4, i % 4) = parse_number(tokens[i], path, number, i + 1);
      const Eigen::Matrix3d r = pose.topLeftCorner<3, 3>();
      const double orthogonality = (r * r.transpose() - Eigen::Matrix3d::Identity()).cwiseAbs().maxCoeff();
      if (orthogonality > 1e-3 || r.determinant() < 0)
        fail_as<DataError>("{}:{}: the 3x3 part is not a rotation (|R R^T - I| = {:.2g}, det {:.3g})", path, number, orthogonality,
             r.determinant());
      poses.push_back(pose);
    }
    if (poses.empty()) fail_as<DataError>("{}: no poses in the file", path);
    if (expected && poses.size() != expected)
      fail_as<DataError>("{}: {} poses for {} images (one pose per image is needed)", path, poses.size(), expected);
    return poses;
  });
}

std::vector<double> read_times_file(const std::string& path) {
  return as_error_kind<DataError>([&] {  // the file readers below raise plain errors
    std::ifstream file(path);
    if (!file) fail_as<DataError>("{}: missing (one timestamp per frame)", path);
    std::vector<double> times;
    std::string line;
    for (size_t number = 1; std::getline(file, line); ++number) {
      const auto tokens = tokens_of(line);
      if (tokens.empty()) continue;
      if (tokens.size() != 1) fail_as<DataError>("{}:{}: one timestamp a line, found {} fields", path, number, tokens.size());
      times.push_back(parse_number(tokens[0], path, number, 1));
      if (times.size() > 1 && !(times.back() > times[times.size() - 2]))
        fail_as<DataError>("{}:{}: timestamp {} does not follow the one before ({}): times must increase", path, number, tokens[0],
             times[times.size() - 2]);
    }
    return times;
  });
}

void write_poses_file(const std::string& path, const std::vector<Pose>& poses) {
  std::string text;
  for (const auto& pose : poses)
    for (int i = 0; i < 12; ++i) text += fmt::format("{:.9e}{}", pose(i / 4, i % 4), i == 11 ? '\n' : ' ');
  write_file(path, text, "poses file");
}

void check_sequence_id(const std::string& id) {
  const bool plain = !id.empty() && id.size() <= 64 && id.front() != '.' &&
                     id.find_first_not_of("ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789_-.") ==
                         std::string::npos;
  if (!plain)
    fail_as<DataError>("sequence id '{}' is not a plain name (letters, digits, '_', '-', '.', not starting with '.'): it names "
         "sequences/<id> and poses/<id>.txt inside the dataset folder",
         id);
}

KittiSequence open_kitti_sequence(const std::string& root, const std::string& id, bool require_poses,
                                  const std::string& camera) {
  check_sequence_id(id);
  KittiSequence s;
  s.id = id;
  s.camera = camera;
  if (!fs::is_directory(root)) fail_as<DataError>("{}: the dataset folder does not exist", root);
  s.directory = (fs::path(root) / "sequences" / id).string();
  if (!fs::is_directory(s.directory)) fail_as<DataError>("{}: no such sequence folder (sequence {})", s.directory, id);
  const fs::path image_dir = fs::path(s.directory) / camera;
  if (!fs::is_directory(image_dir)) fail_as<DataError>("{}: no image folder '{}' in sequence {}", image_dir.string(), camera, id);

  std::vector<std::string> names;
  for (const auto& entry : fs::directory_iterator(image_dir))
    if (entry.path().extension() == ".png") {
      check_regular_input(entry.path().string(), "image");  // a FIFO named as a frame would block its read
      names.push_back(entry.path().filename().string());
    }
  std::sort(names.begin(), names.end());
  if (names.empty()) fail_as<DataError>("{}: no PNG images", image_dir.string());
  if (names.size() < 2) fail_as<DataError>("{}: one image: a sequence needs two frames to make a pair", image_dir.string());
  for (size_t i = 0; i < names.size(); ++i) {
    const std::string expected = fmt::format("{:06d}.png", i);
    if (names[i] != expected)
      fail_as<DataError>("{}: images must be numbered 000000.png, 000001.png, ... without gaps; found '{}' where '{}' belongs",
           image_dir.string(), names[i], expected);
    s.images.push_back((image_dir / names[i]).string());
  }

  const std::string times_path = (fs::path(s.directory) / "times.txt").string();
  s.times = read_times_file(times_path);
  s.files.push_back({"times", times_path});
  if (s.times.size() != s.images.size())
    fail_as<DataError>("{}: {} timestamps for {} images", times_path, s.times.size(), s.images.size());

  const std::string calib_path = (fs::path(s.directory) / "calib.txt").string();
  std::ifstream calib(calib_path);
  s.files.push_back({"calibration", calib_path});
  if (!calib) fail_as<DataError>("{}: missing (the camera matrices P0..P3)", calib_path);
  const std::string wanted = camera == "image_0" ? "P0:" : camera == "image_1" ? "P1:" : camera == "image_3" ? "P3:" : "P2:";
  bool found = false;
  std::string line;
  for (size_t number = 1; std::getline(calib, line); ++number) {
    const auto tokens = tokens_of(line);
    if (tokens.empty() || tokens[0] != wanted) continue;
    if (tokens.size() != 13) fail_as<DataError>("{}:{}: {} needs 12 numbers, found {}", calib_path, number, wanted, tokens.size() - 1);
    for (size_t i = 0; i < 12; ++i) s.projection(i / 4, i % 4) = parse_number(tokens[i + 1], calib_path, number, i + 2);
    found = true;
  }
  if (!found) fail_as<DataError>("{}: no '{}' line for camera {}", calib_path, wanted, camera);

  const std::string poses_path = (fs::path(root) / "poses" / (id + ".txt")).string();
  if (fs::exists(poses_path))
    s.poses = read_poses_file(poses_path, s.images.size()), s.files.push_back({"ground truth", poses_path});
  else if (require_poses)
    fail_as<DataError>("{}: missing: sequence {} has no ground-truth poses", poses_path, id);

  const cv::Mat first = cv::imread(s.images[0], cv::IMREAD_UNCHANGED);
  if (first.empty()) fail_as<DataError>("{}: cannot decode the image (unreadable or truncated PNG)", s.images[0]);
  s.width = first.cols;
  s.height = first.rows;
  return s;
}

void check_images(const KittiSequence& sequence) {
  int channels = 0, depth = 0;
  for (const auto& path : sequence.images) {
    const cv::Mat image = cv::imread(path, cv::IMREAD_UNCHANGED);
    if (image.empty()) fail_as<DataError>("{}: cannot decode the image (unreadable or truncated PNG)", path);
    if (channels == 0) channels = image.channels(), depth = image.depth();
    // What the trainer's pre-flight (read_image_header) refuses, `data check` refuses too.
    if (image.cols != sequence.width || image.rows != sequence.height || image.channels() != channels ||
        image.depth() != depth)
      fail_as<DataError>("{}: image is {}x{} with {} channel(s); the sequence's first ({}) is {}x{} with {}", path, image.cols,
           image.rows, image.channels(), sequence.images.front(), sequence.width, sequence.height, channels);
  }
}

std::vector<std::string> parse_sequence_list(const std::string& text) {
  // KITTI numbers its sequences 00-21; rendered ones may go further. Numbers are read as digits,
  // at most six, so nothing overflows, and a range may not name more than kMaxSequences.
  constexpr int kMaxSequences = 10000;
  std::vector<std::string> ids;
  std::string normalised = text;
  for (char& c : normalised)
    if (c == ',') c = ' ';
  for (const auto& token : tokens_of(normalised)) {
    const size_t dash = token.find('-');
    auto number = [&](const std::string& part) {
      if (part.empty() || part.find_first_not_of("0123456789") != std::string::npos)
        fail_as<DataError>("sequence list '{}': '{}' is not a sequence number (or a range such as 00-10)", text, token);
      if (part.size() > 6) fail_as<DataError>("sequence list '{}': '{}' is not a sequence number (more than six digits)", text, part);
      return std::stoi(part);
    };
    if (dash == std::string::npos) {
      ids.push_back(fmt::format("{:02d}", number(token)));
    } else {
      const int first = number(token.substr(0, dash)), last = number(token.substr(dash + 1));
      if (last < first) fail_as<DataError>("sequence list '{}': range '{}' runs backwards", text, token);
      if (last - first >= kMaxSequences || ids.size() + size_t(last - first) >= size_t(kMaxSequences))
        fail_as<DataError>("sequence list '{}': range '{}' names more than {} sequences", text, token, kMaxSequences);
      for (int i = first; i <= last; ++i) ids.push_back(fmt::format("{:02d}", i));
    }
  }
  if (ids.empty()) fail_as<DataError>("sequence list '{}' names no sequence", text);
  // A sequence named twice would count twice (in training, twice the windows; in eval, twice the score).
  std::vector<std::string> sorted = ids;
  std::sort(sorted.begin(), sorted.end());
  if (const auto twice = std::adjacent_find(sorted.begin(), sorted.end()); twice != sorted.end())
    fail_as<DataError>("sequence list '{}': sequence {} is named twice", text, *twice);
  return ids;
}

}  // namespace magicvo
