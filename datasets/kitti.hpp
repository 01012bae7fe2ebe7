#pragma once
// The KITTI odometry layout as distributed:
//   <root>/sequences/XX/image_2/NNNNNN.png   (image_0 for the grey left camera)
//   <root>/sequences/XX/times.txt            one timestamp (s) per frame
//   <root>/sequences/XX/calib.txt            "P0: 12 numbers" ... "P3:", optionally "Tr:"
//   <root>/poses/XX.txt                      12 numbers per frame: row-major 3x4 [R | t], camera to world
// Sequences 11-21 have no poses: they are readable for prediction. Image sizes are read per
// sequence. Every problem is an Error naming the file (and line and field).
#include <cstdint>
#include <memory>
#include <optional>
#include <utility>
#include <string>
#include <vector>

#include "geometry/pose_geometry.hpp"

namespace magicvo {

// Frames held in memory instead of files (the Python package's arrays): `count` frames of
// `height` x `width` RGB pixels of 8 bits, row after row, frame after frame; `owner` keeps the
// memory alive while a sequence refers to it.
struct FramePixels {
  const uint8_t* data = nullptr;
  size_t count = 0, height = 0, width = 0;
  std::shared_ptr<const void> owner;
  const uint8_t* frame(size_t index) const { return data + index * height * width * 3; }
};

struct KittiSequence {
  std::string id;           // "00"
  std::string directory;    // <root>/sequences/00
  std::string camera;       // "image_2"
  std::vector<std::string> images;  // full paths, frame order
  std::vector<double> times;
  Eigen::Matrix<double, 3, 4> projection = Eigen::Matrix<double, 3, 4>::Zero();  // the camera's P (P2 for image_2)
  std::optional<std::vector<Pose>> poses;  // absent for sequences without ground truth
  int width = 0, height = 0;               // of the first image; all are checked by `check_images`
  // The text files it was read from, each with what it is ("ground truth", "times", ...).
  std::vector<std::pair<std::string, std::string>> files;
  std::shared_ptr<const FramePixels> pixels;  // when set, the frames, in place of `images`

  size_t frames() const { return pixels ? pixels->count : images.size(); }
};

// Reads a poses file (12 finite numbers a line); `expected` frames when non-zero.
std::vector<Pose> read_poses_file(const std::string& path, size_t expected = 0);
void write_poses_file(const std::string& path, const std::vector<Pose>& poses);
// Reads a times file (times.txt: one timestamp in seconds a line, increasing).
std::vector<double> read_times_file(const std::string& path);

// Refuses an id that is not a plain name ("00", "kitti_05"): no path separator, no leading dot.
void check_sequence_id(const std::string& id);

// Opens sequence `id` of the dataset at `root`, checking the layout: the sequence folder, images
// numbered 000000.. without gaps, times.txt and calib.txt consistent with them, and the poses file
// when `require_poses` (or when it exists) with one pose per image.
// (datasets/layouts.hpp's open_sequence opens a sequence in any layout, this one among them.)
KittiSequence open_kitti_sequence(const std::string& root, const std::string& id, bool require_poses,
                                  const std::string& camera = "image_2");

// Decodes every image of the sequence and checks its size; throws naming the first bad file.
void check_images(const KittiSequence& sequence);

// "00,02,04" or "00 02 04" or "0-3" -> {"00", "02", "04"} / {"00", "01", "02", "03"}.
std::vector<std::string> parse_sequence_list(const std::string& text);

}  // namespace magicvo
