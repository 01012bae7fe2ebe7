#pragma once
// Rendered sequences in the KITTI layout: the project's embedded default data.
//
// A trajectory generator with a car's motion at 10 Hz on an urban, residential or highway road
// (speeds, stops, bends and right-angle turns at intersections in KITTI's ranges, pitch and roll
// from the road, the camera's mounting and the car's springs), and a ray caster that renders a street along any trajectory: textured asphalt
// on ground that follows the trajectory's rises and falls, building facades with windows at
// varying distances from the road, poles, parked cars, and sky, seen through a pinhole camera
// with KITTI's P2 intrinsics (scaled to the
// chosen image size). Everything is a pure function of the seed.
#include <cstdint>
#include <string>
#include <vector>

#include "geometry/pose_geometry.hpp"

namespace magicvo {

struct TrajectoryOptions {
  size_t frames = 1000;
  uint64_t seed = 1;
  double hz = 10.0;
  double camera_ahead_m = -1;  // the camera's distance ahead of the rear axle; < 0: drawn from the seed (0.5-1.5 m)
};

// Starts at the identity (KITTI's convention), camera axes x right, y down, z forward.
std::vector<Pose> generate_car_trajectory(const TrajectoryOptions& options);

struct TrajectoryStatistics {
  double length_m = 0;
  double mean_speed = 0, p95_speed = 0, max_speed = 0;  // m/s
  double stopped_fraction = 0;                          // frames below 0.3 m/s
  double mean_abs_yaw_rate = 0, p95_abs_yaw_rate = 0;   // degrees per second
  double pitch_rate_std = 0, roll_rate_std = 0;         // degrees per second
  // How turning and speed go together (a model that only ever saw turns at one speed takes the
  // turn rate for the speed): frames turning at 10 deg/s or more while faster than 7 m/s, and at
  // 3 deg/s or more while slower than 3 m/s (but moving).
  double fast_turning_fraction = 0, slow_turning_fraction = 0;
  // Corners: frames turning at 25 deg/s or more at 2-5 m/s (KITTI's intersections, radius 6-10 m).
  double corner_fraction = 0;
  // How quickly turns are entered and left: the 95th percentile of the change in yaw rate from
  // frame to frame (deg/s^2), over frames turning faster than 5 deg/s.
  double p95_yaw_acceleration = 0;
  // Where the camera rides relative to the point the car turns about: the sideways motion per
  // frame beyond the arc's chord, fitted (least squares) as this distance times the frame's yaw,
  // over frames turning 1 degree or more at 2 m/s or more; NaN with fewer than 20 such frames.
  // A camera on the rear axle gives 0; KITTI's gives 0.7-1.0 m.
  double camera_ahead_m = 0;
  // How the camera sits on the car and the car on its springs (degrees, and degrees per m/s^2):
  // the mean angle of the camera's axis above the direction of travel (over 5 m either side)
  // while moving; least-squares slopes of that angle on the acceleration along the road (a car
  // squats as it speeds up), and of the roll on the lateral acceleration (yaw rate times speed:
  // positive leans into a turn; KITTI's, and the generator's, lean out).
  double pitch_against_travel = 0;
  double pitch_per_acceleration = 0, roll_per_lateral_acceleration = 0;
};
TrajectoryStatistics trajectory_statistics(const std::vector<Pose>& poses, double hz = 10.0);

struct RenderOptions {
  int width = 1241, height = 376;  // KITTI 00-02's image size
  uint64_t seed = 1;               // the scene: buildings, textures, colours
  int supersample = 0;             // rays per pixel along each axis; 0: 2 up to 640x192, 1 above
  unsigned threads = 0;            // 0: one per core
};

// KITTI 00's P2 (left colour camera), scaled from 1241x376 to the rendered size.
Eigen::Matrix<double, 3, 4> kitti_projection(int width, int height);

// The distance straight down from each camera to the rendered road (1.65 m, KITTI's camera height,
// where the ground follows the trajectory): the ground is the road's height along the trajectory,
// spread sideways to the nearest point of the road; buildings, poles and cars stand on it.
std::vector<double> camera_heights_above_road(const std::vector<Pose>& poses);

// Renders `poses` as sequence `id` under `root` in the KITTI layout: sequences/<id>/image_2/*.png,
// times.txt, calib.txt, and poses/<id>.txt. Overwrites what is there.
void render_sequence(const std::string& root, const std::string& id, const std::vector<Pose>& poses,
                     const RenderOptions& options);

}  // namespace magicvo
