#pragma once
// TUM RGB-D's trajectory format, which evo (`evo_ape tum`), DPVO and DROID-SLAM read and write: one
// pose a line, "timestamp tx ty tz qx qy qz qw", the camera's position and orientation in the world
// (a unit quaternion, scalar last); lines starting with '#' are comments. A pose here is the same
// camera-to-world transform as a line of a KITTI poses file.
#include <string>
#include <vector>

#include "core/enum_names.hpp"
#include "geometry/pose_geometry.hpp"

namespace magicvo {

// The formats predict and eval write trajectories in.
enum class PoseFormat { kKitti, kTum };
inline constexpr EnumNames<PoseFormat, 2> kPoseFormatNames{{{PoseFormat::kKitti, "kitti"}, {PoseFormat::kTum, "tum"}}};
constexpr const auto& enum_names(PoseFormat) { return kPoseFormatNames; }

struct TimedPoses {
  std::vector<double> times;  // seconds, increasing
  std::vector<Pose> poses;
};

// Throws naming the file and line: a line of other than 8 numbers, a quaternion far from unit
// length (above 1e-3: a file of some other layout), times that do not increase.
TimedPoses read_tum_file(const std::string& path);
// One line a pose, the quaternion with w >= 0 (q and -q are one rotation: one spelling, one file).
void write_tum_file(const std::string& path, const std::vector<Pose>& poses, const std::vector<double>& times);

// `poses` in `format`; TUM needs one time per pose (seconds), KITTI none.
void write_trajectory(const std::string& path, const std::vector<Pose>& poses, const std::vector<double>& times,
                      PoseFormat format);

}  // namespace magicvo
