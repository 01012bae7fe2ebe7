#include "datasets/tum.hpp"

#include <fmt/format.h>

#include <Eigen/Geometry>
#include <cmath>
#include <fstream>

#include "core/error.hpp"
#include "datasets/kitti.hpp"
#include "io/input_file.hpp"
#include "io/output_file.hpp"

namespace magicvo {

TimedPoses read_tum_file(const std::string& path) {
  return as_error_kind<DataError>([&] {  // the file readers below raise plain errors
    check_regular_input(path, "trajectory file");
    std::ifstream file(path);
    if (!file) fail_as<DataError>("trajectory file {}: cannot read it", path);
    TimedPoses out;
    std::string line;
    for (size_t number = 1; std::getline(file, line); ++number) {
      const auto tokens = tokens_of(line);
      if (tokens.empty() || tokens[0].front() == '#') continue;
      if (tokens.size() != 8)
        fail_as<DataError>("{}:{}: {} fields; TUM's format has 8: timestamp tx ty tz qx qy qz qw", path, number, tokens.size());
      double v[8];
      for (size_t i = 0; i < 8; ++i) v[i] = parse_number(tokens[i], path, number, i + 1);
      const Eigen::Quaterniond q(v[7], v[4], v[5], v[6]);  // Eigen's order: w, x, y, z
      if (std::abs(q.norm() - 1) > 1e-3)
        fail_as<DataError>("{}:{}: the quaternion (qx qy qz qw) = ({} {} {} {}) has length {:.4g}, not 1", path, number, v[4], v[5],
             v[6], v[7], q.norm());
      if (!out.times.empty() && !(v[0] > out.times.back()))
        fail_as<DataError>("{}:{}: timestamp {} does not follow the one before ({}): times must increase", path, number, tokens[0],
             out.times.back());
      Pose pose = Pose::Identity();
      pose.topLeftCorner<3, 3>() = q.normalized().toRotationMatrix();
      pose.topRightCorner<3, 1>() = Eigen::Vector3d(v[1], v[2], v[3]);
      out.times.push_back(v[0]);
      out.poses.push_back(pose);
    }
    if (out.poses.empty()) fail_as<DataError>("{}: no poses in the file", path);
    return out;
  });
}

void write_tum_file(const std::string& path, const std::vector<Pose>& poses, const std::vector<double>& times) {
  if (times.size() != poses.size())
    fail_as<DataError>("{}: TUM's format needs a time per pose: {} poses, {} times", path, poses.size(), times.size());
  std::string text;
  for (size_t i = 0; i < poses.size(); ++i) {
    if (i > 0 && !(times[i] > times[i - 1]))
      fail_as<DataError>("{}: the time of pose {} ({}) does not follow the one before ({})", path, i, times[i], times[i - 1]);
    // KITTI's rotations are printed to 7 digits, a little off orthonormal: the nearest quaternion.
    Eigen::Quaterniond q(Eigen::Matrix3d(poses[i].topLeftCorner<3, 3>()));
    q.normalize();
    if (q.w() < 0) q.coeffs() = -q.coeffs();
    const Eigen::Vector3d t = poses[i].topRightCorner<3, 1>();
    text += fmt::format("{:.9f} {:.9e} {:.9e} {:.9e} {:.9e} {:.9e} {:.9e} {:.9e}\n", times[i], t.x(), t.y(), t.z(),
                        q.x(), q.y(), q.z(), q.w());
  }
  write_file(path, text, "trajectory file");
}

void write_trajectory(const std::string& path, const std::vector<Pose>& poses, const std::vector<double>& times,
                      PoseFormat format) {
  if (format == PoseFormat::kTum) return write_tum_file(path, poses, times);
  write_poses_file(path, poses);
}

}  // namespace magicvo
