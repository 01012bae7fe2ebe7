#pragma once
// Pose geometry on the host (Eigen, double precision).
//
// A pose is a 4x4 rigid transform [R | t] mapping points of a camera frame into the world frame
// (KITTI's camera-to-world convention, camera axes x right, y down, z forward). The network's
// target for a frame pair (i, i+1) is the relative pose inv(T_i) * T_{i+1}, written as six numbers
// (tx, ty, tz, rx, ry, rz): the translation, then Euler angles with
//     R = Ry(ry) * Rx(rx) * Rz(rz),
// i.e. yaw ry about the (downward) y axis first, then pitch rx about x, then roll rz about z.
// Yaw, the angle a car turns through, keeps its full range (-pi, pi]; the singular pitch of
// +-90 degrees is never reached by a car, so the conversion is exact both ways in practice.
#include <Eigen/Dense>
#include <array>
#include <cstddef>
#include <vector>

namespace magicvo {

using Pose = Eigen::Matrix4d;
// The six numbers of a relative pose, the network's output per frame pair.
constexpr size_t kPoseSize = 6;
using PoseVector = std::array<double, kPoseSize>;  // tx, ty, tz, rx, ry, rz

Eigen::Matrix3d rotation_from_euler(double rx, double ry, double rz);
// rx in [-pi/2, pi/2], ry and rz in (-pi, pi].
Eigen::Vector3d euler_from_rotation(const Eigen::Matrix3d& rotation);

PoseVector pose_to_vector(const Pose& pose);
Pose vector_to_pose(const PoseVector& vector);

Pose relative_pose(const Pose& from, const Pose& to);  // inv(from) * to
// The inverse of a rigid transform, exactly: [R^T | -R^T t].
Pose rigid_inverse(const Pose& pose);

// The relative pose vectors of consecutive poses: n poses give n-1 vectors.
std::vector<PoseVector> relative_vectors(const std::vector<Pose>& poses);
// Composes relative pose vectors into an absolute trajectory starting at `start`: n vectors give
// n+1 poses.
std::vector<Pose> compose_trajectory(const std::vector<PoseVector>& relatives, const Pose& start = Pose::Identity());

// Distance travelled: the sum of the translation steps between consecutive poses.
// The distance along the path to each pose from the first (the devkit's trajectoryDistances).
std::vector<double> trajectory_distances(const std::vector<Pose>& poses);
double trajectory_length(const std::vector<Pose>& poses);

}  // namespace magicvo
