#include "geometry/pose_geometry.hpp"

#include <cmath>

namespace magicvo {

Eigen::Matrix3d rotation_from_euler(double rx, double ry, double rz) {
  return (Eigen::AngleAxisd(ry, Eigen::Vector3d::UnitY()) * Eigen::AngleAxisd(rx, Eigen::Vector3d::UnitX()) *
          Eigen::AngleAxisd(rz, Eigen::Vector3d::UnitZ()))
      .toRotationMatrix();
}

Eigen::Vector3d euler_from_rotation(const Eigen::Matrix3d& r) {
  // R = Ry Rx Rz gives R(1,2) = -sin(rx), R(0,2)/R(2,2) = tan(ry), R(1,0)/R(1,1) = tan(rz).
  const double rx = std::asin(std::clamp(-r(1, 2), -1.0, 1.0));
  const double ry = std::atan2(r(0, 2), r(2, 2));
  const double rz = std::atan2(r(1, 0), r(1, 1));
  return {rx, ry, rz};
}

PoseVector pose_to_vector(const Pose& pose) {
  const Eigen::Vector3d angles = euler_from_rotation(pose.topLeftCorner<3, 3>());
  return {pose(0, 3), pose(1, 3), pose(2, 3), angles[0], angles[1], angles[2]};
}

Pose vector_to_pose(const PoseVector& v) {
  Pose pose = Pose::Identity();
  pose.topLeftCorner<3, 3>() = rotation_from_euler(v[3], v[4], v[5]);
  pose.topRightCorner<3, 1>() = Eigen::Vector3d(v[0], v[1], v[2]);
  return pose;
}

Pose rigid_inverse(const Pose& pose) {
  Pose inverse = Pose::Identity();
  const Eigen::Matrix3d rt = pose.topLeftCorner<3, 3>().transpose();
  inverse.topLeftCorner<3, 3>() = rt;
  inverse.topRightCorner<3, 1>() = -rt * pose.topRightCorner<3, 1>();
  return inverse;
}

Pose relative_pose(const Pose& from, const Pose& to) { return rigid_inverse(from) * to; }

std::vector<PoseVector> relative_vectors(const std::vector<Pose>& poses) {
  std::vector<PoseVector> out;
  for (size_t i = 1; i < poses.size(); ++i) out.push_back(pose_to_vector(relative_pose(poses[i - 1], poses[i])));
  return out;
}

std::vector<Pose> compose_trajectory(const std::vector<PoseVector>& relatives, const Pose& start) {
  std::vector<Pose> poses = {start};
  for (const auto& v : relatives) poses.push_back(poses.back() * vector_to_pose(v));
  return poses;
}

std::vector<double> trajectory_distances(const std::vector<Pose>& poses) {
  std::vector<double> distance = {0.0};
  for (size_t i = 1; i < poses.size(); ++i)
    distance.push_back(distance.back() + (poses[i].topRightCorner<3, 1>() - poses[i - 1].topRightCorner<3, 1>()).norm());
  return distance;
}

double trajectory_length(const std::vector<Pose>& poses) {
  double length = 0;
  for (size_t i = 1; i < poses.size(); ++i)
    length += (poses[i].topRightCorner<3, 1>() - poses[i - 1].topRightCorner<3, 1>()).norm();
  return length;
}

}  // namespace magicvo
