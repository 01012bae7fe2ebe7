#pragma once
// The layouts a dataset's sequences come in. A dataset folder (`--data`, `data.root`) holds
// sequences, each found by its id in its own layout, and each opens into the same KittiSequence the
// rest of the project reads: frames in time order, a time per frame, and with ground truth one
// camera-to-world pose per frame (camera axes x right, y down, z forward, as KITTI's and TUM's).
//   kitti  <root>/sequences/<id>/ and <root>/poses/<id>.txt (datasets/kitti.hpp).
//   tum    <root>/<id>/rgb.txt ("time file" a line) and groundtruth.txt (TUM's trajectory format,
//          the colour camera's pose): each frame takes the ground-truth pose nearest in time within
//          max_time_difference, matched as TUM's associate.py matches them (the closest pairs first,
//          each stamp used once); frames that find none are left out.
//   euroc  <root>/<id>/mav0/cam0/data.csv ("#timestamp [ns],filename"), cam0/data/, cam0/sensor.yaml
//          (T_BS: the camera in the body frame) and state_groundtruth_estimate0/data.csv (the
//          body's pose, q as w x y z): the camera's pose is the body's times T_BS, associated as
//          TUM's. The grey frames are read as three equal channels.
//   plain  <root>/<id>/images/ (any naming, natural order) and poses.txt, one pose per image in
//          KITTI's form (12 numbers) or TUM's (8: the times come with them), and times.txt
//          (optional: else the images' names where they are times).
// `auto` finds the layout from the folder.
#include <string>
#include <utility>
#include <vector>

#include "core/enum_names.hpp"
#include "datasets/kitti.hpp"

namespace magicvo {

enum class DataLayout { kAuto, kKitti, kTum, kEuroc, kPlain };
inline constexpr EnumNames<DataLayout, 5> kDataLayoutNames{{{DataLayout::kAuto, "auto"},
                                                            {DataLayout::kKitti, "kitti"},
                                                            {DataLayout::kTum, "tum"},
                                                            {DataLayout::kEuroc, "euroc"},
                                                            {DataLayout::kPlain, "plain"}}};
constexpr const auto& enum_names(DataLayout) { return kDataLayoutNames; }

// How the sequences of a dataset are read (data.layout, data.camera, data.max_time_difference).
struct SequenceSource {
  DataLayout layout = DataLayout::kAuto;
  std::string camera = "image_2";     // KITTI's camera folder
  double max_time_difference = 0.02;  // seconds; associate.py's default
};

// The layout of sequence `id` under `root`; throws naming the files looked for when none fits.
DataLayout detect_layout(const std::string& root, const std::string& id);

// Opens and checks sequence `id` of `root` in its layout; poses are required when `require_poses`.
// Every problem is an Error naming the file and line.
KittiSequence open_sequence(const std::string& root, const std::string& id, bool require_poses,
                            const SequenceSource& source = {});

// The ids of every sequence under `root`, in any layout, sorted (for `data check`).
std::vector<std::string> sequences_in(const std::string& root);

// associate.py's matching of two increasing lists of times: every pair closer than
// `max_difference`, the closest first, each time used once; returned as (i, j) in the order of i.
std::vector<std::pair<size_t, size_t>> associate_times(const std::vector<double>& first,
                                                       const std::vector<double>& second, double max_difference);

}  // namespace magicvo
