// The car's motion (generate_car_trajectory): a road profile drawn from the seed, driven at 10 Hz
// with KITTI's speeds, stops, bends and turns, the camera's mounting and the body on its springs.
#include <algorithm>
#include <cmath>

#include "core/error.hpp"
#include "core/math.hpp"
#include "core/random.hpp"
#include "datasets/synth.hpp"
#include "datasets/synth/common.hpp"

namespace magicvo {

using synth::clamp;
using synth::kCameraHeight;

namespace {

// How a road is driven: KITTI's sequences are urban (00, 05, 07: stops, right-angle turns at
// intersections), residential (09, 10: faster, fewer stops) and highway (01: 20-25 m/s, hardly any
// turning). Each generated trajectory drives one of them, chosen by its seed.
struct RoadProfile {
  double cruise_low, cruise_high;  // m/s
  double slow_low, slow_high;      // the slower stretches
  double stop_chance;              // per speed decision
  double crawl_chance;             // per speed decision: a stretch at 1-4 m/s (traffic, a car park)
  double gentle_curvature;         // the largest curvature of a gentle bend (1/m)
  double turn_chance;              // per steering decision: a right-angle turn at an intersection
  double bend_chance;              // per steering decision: a sharper bend of 15-60 m radius
  double bumpiness;                // scale of the pitch and roll of the road and the suspension
};

// Bends: KITTI turns at 1-3 degrees per frame at 7-11 m/s as well as at intersections (4.7 % of
// the frames of 03, 05, 07 and 09), so the turn rate does not tell the speed.
const RoadProfile kUrban{8.5, 13, 5, 8.5, 0.16, 0.08, 0.015, 0.25, 0.12, 1.6};
const RoadProfile kResidential{9, 15, 5, 9, 0.05, 0.04, 0.012, 0.1, 0.2, 1.3};
const RoadProfile kHighway{20, 26, 14, 20, 0.0, 0.0, 0.0025, 0.0, 0.0, 1.0};

}  // namespace

namespace {

// How the camera sits on the car and the car on the road, drawn per trajectory (radians, and
// radians per m/s^2). KITTI's ground truth (00-10): the camera looks 1.0-1.2 deg down against the
// road (03: 0.35 up, 08: 1.8 down), pitches up 0.1-0.3 deg per m/s^2 of acceleration, rolls
// 0-1.1 deg per m/s^2 out of a turn, and rolls slowly with the road by 1.3-3 deg (sd).
struct Attitude {
  double mount_pitch = 0, mount_roll = 0;
  double squat_per_acceleration = 0, lean_per_acceleration = 0;
  double camber_std = 0;
};

// The car of generate_car_trajectory, one frame at a time: its speed (cruising, slow driving,
// stops, braking for a turn), its steering (straight stretches, bends, right-angle turns) and the
// road's pitch, roll and bounce. The random draws happen in a fixed order, so a seed is a trajectory.
struct Car {
  // (x, z) is the rear axle's middle, the point the car turns about; the camera rides
  // `camera_ahead` metres in front of it, so in a turn it also moves sideways, towards the inside
  // (KITTI's camera by its ground truth: 0.7-1.0 m, see TrajectoryStatistics). The axle starts
  // behind the origin, so the camera starts at it.
  Car(const RoadProfile& road, HostRandom& random, double surface, double camera_ahead, const Attitude& attitude,
      double dt)
      : road(road), random(random), surface(surface), camera_ahead(camera_ahead), attitude(attitude), dt(dt),
        z(-camera_ahead), speed(random.uniform(road.slow_low, road.cruise_high)), target_speed(speed),
        last_speed(speed) {
    camber_from = camber = draw_camber();  // already under way
    camber_to = draw_camber();
  }

  Pose pose() const {
    Pose pose = Pose::Identity();
    pose.topLeftCorner<3, 3>() = rotation_from_euler(attitude.mount_pitch + pitch + squat, heading,
                                                     attitude.mount_roll + roll + camber + lean);
    pose.topRightCorner<3, 1>() =
        Eigen::Vector3d(x + camera_ahead * std::sin(heading), bump, z + camera_ahead * std::cos(heading));
    return pose;
  }

  // Speed: segments of cruising, slow driving and stops, with bounded acceleration.
  void drive() {
    if (turn_left > 0) {
      target_speed = turn_speed;
    } else if (stop_timer > 0) {
      --stop_timer;
      target_speed = 0;
      if (stop_timer == 0) {
        target_speed = random.uniform(road.slow_low, road.cruise_high);
        // A stop at a junction: half the time the car turns there as it pulls away (KITTI's
        // turning below 3 m/s: up to 8.6 % of a sequence's frames).
        if (random.uniform() < 0.5) start_corner();
      }
    } else if (--speed_timer <= 0) {
      const double choice = random.uniform();
      if (choice < road.stop_chance && speed > 2) {
        target_speed = 0;
        stop_timer = int(random.uniform(20, 80));  // 2-8 s at a light or a junction
      } else if (choice < road.stop_chance + road.crawl_chance) {
        target_speed = random.uniform(1, 4);
      } else {
        target_speed = choice < 0.35 ? random.uniform(road.slow_low, road.slow_high)
                                     : random.uniform(road.cruise_low, road.cruise_high);
      }
      speed_timer = int(random.uniform(50, 150));
    }
    const double acceleration = clamp(target_speed - speed, -3.0 * dt, 2.0 * dt);
    speed = std::max(0.0, speed + acceleration);
  }

  // Steering: straight stretches, gentle and sharper bends, and right-angle turns; yaw rate within
  // ~43 deg/s and lateral acceleration within ~3.5 m/s^2, curvature changing smoothly.
  void steer() {
    if (turn_left > 0) {
      // Braking first; the arc starts near the turn's speed, and ends early by the angle the
      // curvature's ramp back to straight still adds.
      in_arc = in_arc || speed <= turn_speed + 0.7;
      target_curvature = in_arc ? turn_sign / turn_radius : 0;
      const double ramp_down = curvature * curvature * speed * dt / (2 * curvature_step());
      if (in_arc) turn_left -= std::abs(curvature) * speed * dt;
      if (in_arc && turn_left <= ramp_down) {
        turn_left = 0, in_arc = false, target_curvature = 0;
        curve_timer = int(random.uniform(30, 80));
        target_speed = random.uniform(road.slow_low, road.cruise_high);  // out of the turn, it speeds up again
      }
    } else if (--curve_timer <= 0) {
      const double choice = random.uniform();
      if (choice < road.turn_chance && speed > 1.5) {
        start_corner();
      } else if (choice < road.turn_chance + road.bend_chance && speed > 3) {
        // A bend of 20-115 degrees at the speed a lateral acceleration of 2-3.5 m/s^2 allows, or
        // the car's own if slower.
        const double angle = random.uniform(0.35, 2.0);
        const double radius = random.uniform(15, 60);
        start_turn(angle, radius, std::min(speed, std::sqrt(random.uniform(2, 3.5) * radius)));
      } else if (choice < road.turn_chance + road.bend_chance + 0.4) {
        target_curvature = 0;
      } else {
        target_curvature = random.uniform(-1, 1) * road.gentle_curvature;
      }
      curve_timer = int(random.uniform(20, 80));
    }
    const double limit = std::min(0.75 / std::max(speed, 0.5), 3.5 / std::max(speed * speed, 0.25));
    const double wanted = clamp(target_curvature, -limit, limit);
    curvature += clamp(wanted - curvature, -curvature_step(), curvature_step());
  }

  // How far the curvature may change in a frame: a steering rate of 0.2 /m a second, and a yaw
  // acceleration within 0.5 rad/s^2 (29 deg/s^2; KITTI's 95th percentile in turns: 19-38), so a
  // turn is entered over a second or two.
  double curvature_step() const { return std::min(0.2, 0.5 / std::max(speed, 1.0)) * dt; }

  // The move over one frame, and pitch and roll from the road and the suspension (AR(1)
  // processes), a little bounce.
  void move() {
    // Along the chord of the frame's arc: at half its turn (a step along the new heading would
    // move the axle sideways as a camera 0.27 m ahead of it does, at 5.4 m/s).
    const double turn = curvature * speed * dt;
    x += speed * dt * std::sin(heading + turn / 2);
    z += speed * dt * std::cos(heading + turn / 2);
    heading += turn;
    if (heading > kPi) heading -= 2 * kPi;
    if (heading <= -kPi) heading += 2 * kPi;
    pitch = 0.97 * pitch + random.uniform(-1, 1) * 0.0028 * surface * road.bumpiness * (0.4 + 0.06 * speed);
    roll = 0.97 * roll + random.uniform(-1, 1) * 0.0019 * surface * road.bumpiness * (0.5 + 0.05 * speed);
    bump = 0.9 * bump + random.uniform(-1, 1) * 0.003;
    // The body on its springs (a 0.3 s lag): it squats as the car speeds up and dives as it
    // brakes, and leans out of a turn, as KITTI's does (0-1.1 deg per m/s^2): a body that leaned
    // into turns would give a model a cue to read the turn from that KITTI lacks.
    const double lag = dt / 0.3;
    squat += lag * (attitude.squat_per_acceleration * (speed - last_speed) / dt - squat);
    lean += lag * (-attitude.lean_per_acceleration * curvature * speed * speed - lean);
    last_speed = speed;
    // The road's camber and crown, which change along the road (KITTI's roll keeps 0.6-0.75 of
    // itself over 5 s): eased between values drawn every kCamberSpacing metres.
    travelled += speed * dt;
    while (travelled > kCamberSpacing) {
      travelled -= kCamberSpacing;
      camber_from = camber_to;
      camber_to = draw_camber();
    }
    const double f = travelled / kCamberSpacing;
    camber = camber_from + (camber_to - camber_from) * f * f * (3 - 2 * f);
  }

  // A camber of the road's spread (uniform, sd camber_std).
  double draw_camber() { return random.uniform(-1, 1) * std::sqrt(3.0) * attitude.camber_std; }

  static constexpr double kCamberSpacing = 50.0;
  const RoadProfile& road;
  HostRandom& random;
  const double surface, camera_ahead;
  const Attitude attitude;
  const double dt;
  double x = 0, z, heading = 0, speed;
  double target_speed, curvature = 0, target_curvature = 0;
  double pitch = 0, roll = 0, bump = 0;             // the road's and the suspension's quick motions
  double squat = 0, lean = 0, last_speed;
  double camber = 0, camber_from = 0, camber_to = 0, travelled = 0;
  int speed_timer = 0, curve_timer = 0, stop_timer = 0;
  // An intersection: a right angle of 5-14 m radius (KITTI's: 6-16 m, median 9) at the speed a
  // lateral acceleration of 0.5-3.5 m/s^2 allows (KITTI's median: 2-3), so a tight corner is taken
  // slowly (3-4 m/s at 30 deg/s and more, as in KITTI 05 and 07, and 2-3 m/s in 07).
  void start_corner() {
    const double radius = random.uniform(5, 14);
    start_turn(kPi / 2, radius, std::min(7.5, std::sqrt(random.uniform(0.5, 3.5) * radius)));
  }
  // A turn (an intersection or a bend): brake to the turn's speed, then an arc of its angle. The
  // callers draw the arguments one statement at a time: the order of a call's arguments is unspecified.
  void start_turn(double angle, double radius, double entry_speed) {
    turn_left = angle;
    turn_sign = random.uniform() < 0.5 ? -1 : 1;
    turn_radius = radius;
    turn_speed = entry_speed;
    target_curvature = 0;
  }
  double turn_left = 0, turn_sign = 0, turn_radius = 0, turn_speed = 0;
  bool in_arc = false;
};

}  // namespace

std::vector<Pose> generate_car_trajectory(const TrajectoryOptions& o) {
  if (o.frames < 2) fail_as<DataError>("trajectory: at least 2 frames are needed, got {}", o.frames);
  HostRandom random(o.seed * 0x9E3779B97F4A7C15ull + 17);
  const double draw = random.uniform();
  const RoadProfile& road = draw < 0.45 ? kUrban : draw < 0.8 ? kResidential : kHighway;
  const double surface = random.uniform(0.6, 1.5);  // how rough this road is: KITTI's pitch rates vary 2.5x
  const double drawn_ahead = random.uniform(0.5, 1.5);  // where the camera is mounted: cars differ
  const double degree = kPi / 180;
  Attitude attitude;
  attitude.mount_pitch = random.uniform(-1.6, 0.5) * degree;
  attitude.mount_roll = random.uniform(-0.5, 1.5) * degree;
  attitude.squat_per_acceleration = random.uniform(0.05, 0.35) * degree;
  attitude.lean_per_acceleration = random.uniform(-0.1, 1.0) * degree;
  attitude.camber_std = random.uniform(0.8, 2.2) * degree;
  Car car(road, random, surface, o.camera_ahead_m >= 0 ? o.camera_ahead_m : drawn_ahead, attitude, 1.0 / o.hz);
  // KITTI's poses are the camera's relative to its first: with the camera pitched and rolled on
  // the car, the level road is tilted in that frame, as it is in KITTI's.
  const Pose first_inverse = rigid_inverse(car.pose());
  std::vector<Pose> poses;
  poses.reserve(o.frames);
  for (size_t i = 0; i < o.frames; ++i) {
    poses.push_back(i == 0 ? Pose::Identity() : Pose(first_inverse * car.pose()));
    car.drive();
    car.steer();
    car.move();
  }
  return poses;
}

}  // namespace magicvo
