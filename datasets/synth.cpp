#include "datasets/synth.hpp"

#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>

#include <algorithm>
#include <array>
#include <atomic>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <mutex>
#include <thread>
#include <unordered_map>

#include "core/error.hpp"
#include "io/output_file.hpp"
#include "core/math.hpp"
#include "core/random.hpp"
#include "datasets/kitti.hpp"

namespace magicvo {

namespace fs = std::filesystem;

namespace {

constexpr double kCameraHeight = 1.65;  // KITTI's camera height above the road, metres

double clamp(double v, double lo, double hi) { return std::min(std::max(v, lo), hi); }

}  // namespace

// --- trajectory --------------------------------------------------------------------------------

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
// the frames of 03, 05, 07 and 09; recipe v3, without bends, had none), so the turn rate does not
// tell the speed.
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
    // brakes, and leans out of a turn. Until recipe v6 it leaned into turns, 1.1-2.2 deg per m/s^2
    // (KITTI: outwards, 0-1.1), which a model learnt to read the turn from and KITTI lacks.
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
  if (o.frames < 2) fail("trajectory: at least 2 frames are needed, got {}", o.frames);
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

namespace {

double mean(const std::vector<double>& v) {
  double sum = 0;
  for (double x : v) sum += x;
  return sum / v.size();
}

// The slope of y on x (least squares, both centred); 0 without spread in x.
double least_squares_slope(const std::vector<double>& x, const std::vector<double>& y) {
  const double mx = mean(x), my = mean(y);
  double sxy = 0, sxx = 0;
  for (size_t i = 0; i < x.size(); ++i) sxy += (x[i] - mx) * (y[i] - my), sxx += (x[i] - mx) * (x[i] - mx);
  return sxx > 0 ? sxy / sxx : 0.0;
}

// TrajectoryStatistics' attitude figures, from the speeds (m/s) and signed yaw rates (deg/s) of
// the relative poses.
void add_attitude_figures(const std::vector<Pose>& poses, const std::vector<double>& speeds,
                          const std::vector<double>& signed_yaw_rates, double hz, TrajectoryStatistics& s) {
  // The direction of travel over 5 m of path either side, in each moving camera's frame.
  const std::vector<double> along = trajectory_distances(poses);
  std::vector<double> travel_pitch, acceleration;
  for (size_t i = 1, lo = 0, hi = 0; i + 1 < poses.size(); ++i) {
    while (along[i] - along[lo] > 5) ++lo;
    while (hi + 1 < poses.size() && along[hi + 1] - along[i] <= 5) ++hi;
    if (speeds[i] < 1 || along[hi] - along[lo] < 2) continue;
    const Eigen::Vector3d travel = poses[i].topLeftCorner<3, 3>().transpose() *
                                   (poses[hi].topRightCorner<3, 1>() - poses[lo].topRightCorner<3, 1>());
    travel_pitch.push_back(std::atan2(travel.y(), travel.z()) * 180 / kPi);  // y down: above the axis is up
    acceleration.push_back((speeds[i] - speeds[i - 1]) * hz);
  }
  if (!travel_pitch.empty()) {
    s.pitch_against_travel = mean(travel_pitch);
    s.pitch_per_acceleration = least_squares_slope(acceleration, travel_pitch);
  }
  std::vector<double> lateral, roll;
  for (size_t i = 0; i < speeds.size(); ++i) {
    lateral.push_back(signed_yaw_rates[i] * kPi / 180 * speeds[i]);
    roll.push_back(euler_from_rotation(poses[i].topLeftCorner<3, 3>()).z() * 180 / kPi);
  }
  s.roll_per_lateral_acceleration = least_squares_slope(lateral, roll);
}

}  // namespace

TrajectoryStatistics trajectory_statistics(const std::vector<Pose>& poses, double hz) {
  TrajectoryStatistics s;
  s.length_m = trajectory_length(poses);
  const auto relatives = relative_vectors(poses);
  std::vector<double> speeds, signed_yaw_rates, yaw_rates, pitch_rates, roll_rates;
  for (const auto& v : relatives) {
    speeds.push_back(std::sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2]) * hz);
    pitch_rates.push_back(v[3] * hz * 180 / kPi);
    signed_yaw_rates.push_back(v[4] * hz * 180 / kPi);
    yaw_rates.push_back(std::abs(signed_yaw_rates.back()));
    roll_rates.push_back(v[5] * hz * 180 / kPi);
  }
  if (speeds.empty()) return s;
  auto percentile = [](std::vector<double> v, double p) {
    std::sort(v.begin(), v.end());
    return v[std::min(v.size() - 1, size_t(p * (v.size() - 1)))];
  };
  auto deviation = [&](const std::vector<double>& v) {
    const double m = mean(v);
    double sum = 0;
    for (double x : v) sum += (x - m) * (x - m);
    return std::sqrt(sum / v.size());
  };
  s.mean_speed = mean(speeds);
  s.p95_speed = percentile(speeds, 0.95);
  s.max_speed = *std::max_element(speeds.begin(), speeds.end());
  s.stopped_fraction = double(std::count_if(speeds.begin(), speeds.end(), [](double v) { return v < 0.3; })) / speeds.size();
  s.mean_abs_yaw_rate = mean(yaw_rates);
  s.p95_abs_yaw_rate = percentile(yaw_rates, 0.95);
  s.pitch_rate_std = deviation(pitch_rates);
  s.roll_rate_std = deviation(roll_rates);
  size_t fast_turning = 0, slow_turning = 0;
  for (size_t i = 0; i < speeds.size(); ++i) {
    fast_turning += speeds[i] > 7 && yaw_rates[i] >= 10;
    slow_turning += speeds[i] >= 0.3 && speeds[i] < 3 && yaw_rates[i] >= 3;
  }
  s.fast_turning_fraction = double(fast_turning) / speeds.size();
  s.slow_turning_fraction = double(slow_turning) / speeds.size();
  std::vector<double> yaw_accelerations;
  size_t corners = 0;
  for (size_t i = 0; i < speeds.size(); ++i) {
    corners += speeds[i] >= 2 && speeds[i] < 5 && yaw_rates[i] >= 25;
    if (i + 1 < speeds.size() && yaw_rates[i] > 5)
      yaw_accelerations.push_back(std::abs(signed_yaw_rates[i + 1] - signed_yaw_rates[i]) * hz);
  }
  s.corner_fraction = double(corners) / speeds.size();
  s.p95_yaw_acceleration = yaw_accelerations.empty() ? 0.0 : percentile(yaw_accelerations, 0.95);
  // A point on the axle moves along the arc's chord, at half the frame's yaw to the side; a
  // camera d ahead of it moves d * yaw further sideways (to first order).
  double sum_xy = 0, sum_yy = 0;
  size_t turning = 0;
  for (const auto& v : relatives) {
    const double yaw = v[4];
    if (std::abs(yaw) < kPi / 180 || std::sqrt(v[0] * v[0] + v[2] * v[2]) * hz < 2) continue;
    const double beyond_chord = v[0] - v[2] * std::tan(yaw / 2);
    sum_xy += beyond_chord * yaw, sum_yy += yaw * yaw, ++turning;
  }
  s.camera_ahead_m = turning >= 20 ? sum_xy / sum_yy : std::nan("");
  add_attitude_figures(poses, speeds, signed_yaw_rates, hz, s);
  return s;
}

// --- scene -------------------------------------------------------------------------------------

namespace {

// A hash of integer lattice coordinates to [0, 1), for procedural textures.
double lattice(int64_t a, int64_t b, uint64_t seed) {
  uint64_t h = seed ^ (uint64_t(a) * 0x9E3779B97F4A7C15ull) ^ (uint64_t(b) * 0xC2B2AE3D27D4EB4Full);
  h ^= h >> 33;
  h *= 0xFF51AFD7ED558CCDull;
  h ^= h >> 33;
  h *= 0xC4CEB9FE1A85EC53ull;
  h ^= h >> 33;
  return double(h >> 11) * (1.0 / 9007199254740992.0);
}

// Smooth value noise in [0, 1).
double value_noise(double u, double v, uint64_t seed) {
  const double fu = std::floor(u), fv = std::floor(v);
  const int64_t iu = int64_t(fu), iv = int64_t(fv);
  double tu = u - fu, tv = v - fv;
  tu = tu * tu * (3 - 2 * tu);
  tv = tv * tv * (3 - 2 * tv);
  const double a = lattice(iu, iv, seed), b = lattice(iu + 1, iv, seed), c = lattice(iu, iv + 1, seed),
               d = lattice(iu + 1, iv + 1, seed);
  return (a * (1 - tu) + b * tu) * (1 - tv) + (c * (1 - tu) + d * tu) * tv;
}

double fractal_noise(double u, double v, uint64_t seed) {
  return 0.5 * value_noise(u, v, seed) + 0.3 * value_noise(2.1 * u, 2.1 * v, seed + 1) +
         0.2 * value_noise(4.3 * u, 4.3 * v, seed + 2);
}

enum class Material { kFacade, kPole, kCar };

// A box standing on the road, rotated by `yaw` about the vertical (y) axis.
struct Box {
  Eigen::Vector3d center;  // y at the middle of its height
  Eigen::Vector3d half;    // half extents along its own x (across), y (height), z (along)
  double yaw = 0, cos_yaw = 1, sin_yaw = 0;
  Eigen::Vector3d colour;
  Material material = Material::kFacade;
  uint64_t texture_seed = 0;
  double window_width = 2.5, window_height = 3.0;
};

struct Hit {
  double distance = INFINITY;
  Eigen::Vector3d colour{0, 0, 0};
};

// The ground under the street. The road's height follows the trajectory: the camera's height plus
// KITTI's 1.65 m, fitted by a local line over 10 m of road (a bounce is the car's, not the
// road's). A trajectory whose road stays within 5 cm of level keeps the plane through its start
// (generated ones do, and render as before). Otherwise each 300 m stretch of road has a height
// field of its own (a 2 m grid, each cell at the height of the nearest road of the stretch and
// the 150 m either side of it), so a road that passes the same place twice at two heights is
// right both times; and each frame sees its stretch's field moved to meet the road exactly under
// its camera (KITTI's ground truth drifts in height where a car stands or a loop closes).
class Terrain {
 public:
  explicit Terrain(double level) : level_(level) {}
  // The field of samples [first, last) of the road (xz positions, heights).
  Terrain(const std::vector<Eigen::Vector2d>& xz, const std::vector<double>& road, size_t first, size_t last)
      : flat_(false) {
    Eigen::Vector2d lo = xz[first], hi = xz[first];
    for (size_t i = first; i < last; ++i) lo = lo.cwiseMin(xz[i]), hi = hi.cwiseMax(xz[i]);
    origin_ = lo - Eigen::Vector2d(kMargin, kMargin);
    nx_ = size_t((hi.x() - lo.x() + 2 * kMargin) / kCell) + 2;
    nz_ = size_t((hi.y() - lo.y() + 2 * kMargin) / kCell) + 2;
    height_.assign(nx_ * nz_, 0.0f);
    std::vector<char> seen(nx_ * nz_, 0);
    std::vector<size_t> queue;
    auto seed_cell = [&](const Eigen::Vector2d& p, double h) {
      const long ix = std::lround((p.x() - origin_.x()) / kCell), iz = std::lround((p.y() - origin_.y()) / kCell);
      const size_t c = size_t(iz) * nx_ + size_t(ix);
      if (seen[c]) return;
      seen[c] = 1;
      height_[c] = float(h);
      queue.push_back(c);
    };
    seed_cell(xz[first], road[first]);
    for (size_t i = first + 1; i < last; ++i) {  // every cell the road passes through, at 0.5 m steps
      const double length = (xz[i] - xz[i - 1]).norm();
      const int steps = std::max(1, int(std::ceil(length / 0.5)));
      for (int k = 1; k <= steps; ++k) {
        const double f = double(k) / steps;
        seed_cell(xz[i - 1] + f * (xz[i] - xz[i - 1]), road[i - 1] + f * (road[i] - road[i - 1]));
      }
    }
    for (size_t head = 0; head < queue.size(); ++head) {  // outwards: each cell takes its nearest road cell's height
      const size_t c = queue[head], cx = c % nx_, cz = c / nx_;
      for (int dz = -1; dz <= 1; ++dz)
        for (int dx = -1; dx <= 1; ++dx) {
          const long x = long(cx) + dx, z = long(cz) + dz;
          if (x < 0 || z < 0 || x >= long(nx_) || z >= long(nz_)) continue;
          const size_t n = size_t(z) * nx_ + size_t(x);
          if (seen[n]) continue;
          seen[n] = 1;
          height_[n] = height_[c];
          queue.push_back(n);
        }
    }
    // The road's steepest grade bounds how fast a ray closes on the ground (where two stretches of
    // road meet at different heights the field has a step, which the march finds by its sign).
    double steepest = 0;
    for (size_t i = first + 1; i < last; ++i) {
      const double run = (xz[i] - xz[i - 1]).norm();
      if (run > 0.5) steepest = std::max(steepest, std::abs(road[i] - road[i - 1]) / run);
    }
    slope_ = clamp(1.5 * steepest, 0.01, 0.3);
  }

  // The ground's y (down) at (x, z).
  double height(double x, double z) const {
    if (flat_) return level_;
    const double fx = clamp((x - origin_.x()) / kCell, 0.0, double(nx_ - 1) - 1e-9);
    const double fz = clamp((z - origin_.y()) / kCell, 0.0, double(nz_ - 1) - 1e-9);
    const size_t ix = size_t(fx), iz = size_t(fz);
    const double u = fx - double(ix), v = fz - double(iz);
    const float* row = &height_[iz * nx_ + ix];
    return (1 - v) * ((1 - u) * row[0] + u * row[1]) + v * ((1 - u) * row[nx_] + u * row[nx_ + 1]);
  }

  // The distance along a ray (unit direction) to the ground raised by `offset`, if below `limit`;
  // else INFINITY.
  double intersect(const Eigen::Vector3d& origin, const Eigen::Vector3d& direction, double limit,
                   double offset) const {
    if (flat_) {
      if (direction.y() <= 1e-6) return INFINITY;
      const double t = (level_ + offset - origin.y()) / direction.y();
      return t > 0 && t < limit ? t : INFINITY;
    }
    // March: the gap above the ground shrinks at most at `rate` per metre of ray, so a step of
    // gap / rate cannot cross it; the crossing is then placed by linear interpolation.
    const double rate = direction.y() + slope_ * std::hypot(direction.x(), direction.z());
    if (rate <= 1e-9) return INFINITY;  // a ray rising faster than any slope
    double t = 0, gap = height(origin.x(), origin.z()) + offset - origin.y();
    if (gap <= 0) return INFINITY;  // under the ground: nothing to see of it
    const double far = std::min(limit, kFar);
    for (int step = 0; step < 200 && t < far; ++step) {
      const double dt = std::max(gap / rate, 0.05 + 0.02 * t);
      const Eigen::Vector3d p = origin + (t + dt) * direction;
      const double next = height(p.x(), p.z()) + offset - p.y();
      if (next <= 0) {
        const double hit = t + dt * gap / (gap - next);
        return hit < limit ? hit : INFINITY;
      }
      t += dt;
      gap = next;
    }
    return INFINITY;
  }

 private:
  static constexpr double kCell = 2.0, kMargin = 150.0, kFar = 300.0;
  bool flat_ = true;
  double level_ = kCameraHeight, slope_ = 0.01;
  Eigen::Vector2d origin_{0, 0};
  size_t nx_ = 0, nz_ = 0;
  std::vector<float> height_;
};

class Ground {
 public:
  explicit Ground(const std::vector<Pose>& poses) {
    std::vector<Eigen::Vector2d> xz;
    std::vector<double> y, s;
    for (const auto& pose : poses) {
      const Eigen::Vector2d p(pose(0, 3), pose(2, 3));
      s.push_back(xz.empty() ? 0.0 : s.back() + (p - xz.back()).norm());
      xz.push_back(p);
      y.push_back(pose(1, 3) + kCameraHeight);
    }
    std::vector<double> road(y.size());
    for (size_t i = 0, lo = 0, hi = 0; i < y.size(); ++i) {  // a line fitted to +-5 m of road, at the sample
      while (s[i] - s[lo] > kFit) ++lo;
      while (hi + 1 < y.size() && s[hi + 1] - s[i] <= kFit) ++hi;
      double n = 0, ms = 0, my = 0, sss = 0, ssy = 0;
      for (size_t j = lo; j <= hi; ++j) n += 1, ms += s[j], my += y[j];
      ms /= n, my /= n;
      for (size_t j = lo; j <= hi; ++j) sss += (s[j] - ms) * (s[j] - ms), ssy += (s[j] - ms) * (y[j] - my);
      road[i] = sss > 1e-9 ? my + ssy / sss * (s[i] - ms) : my;
    }
    const auto [low, high] = std::minmax_element(road.begin(), road.end());
    frame_stretch_.assign(poses.size(), 0);
    if (*high - *low < kLevel) {
      stretches_.emplace_back(y.front());
      return;
    }
    const size_t count = size_t(s.back() / kStretch) + 1;
    for (size_t k = 0; k < count; ++k) {
      const double from = double(k) * kStretch - kOverlap, to = double(k + 1) * kStretch + kOverlap;
      const size_t first = size_t(std::lower_bound(s.begin(), s.end(), from) - s.begin());
      const size_t last = std::max(first + 1, size_t(std::upper_bound(s.begin(), s.end(), to) - s.begin()));
      stretches_.emplace_back(xz, road, first, last);
    }
    offset_.resize(poses.size());
    for (size_t i = 0; i < poses.size(); ++i) {
      frame_stretch_[i] = std::min(count - 1, size_t(s[i] / kStretch));
      offset_[i] = y[i] - stretches_[frame_stretch_[i]].height(xz[i].x(), xz[i].y());
    }
  }

  // The ground frame i sees (and the boxes placed from its stretch of road stand on).
  double height(size_t frame, double x, double z) const { return stretch(frame).height(x, z) + offset(frame); }
  double intersect(size_t frame, const Eigen::Vector3d& origin, const Eigen::Vector3d& direction, double limit) const {
    return stretch(frame).intersect(origin, direction, limit, offset(frame));
  }

 private:
  static constexpr double kFit = 5.0, kLevel = 0.05, kStretch = 300.0, kOverlap = 150.0;
  const Terrain& stretch(size_t frame) const { return stretches_[frame_stretch_[std::min(frame, frame_stretch_.size() - 1)]]; }
  double offset(size_t frame) const { return offset_.empty() ? 0.0 : offset_[std::min(frame, offset_.size() - 1)]; }
  std::vector<Terrain> stretches_;
  std::vector<size_t> frame_stretch_;
  std::vector<double> offset_;  // per frame: the road under the camera minus the field's height there
};

class Street {
 public:
  Street(const std::vector<Pose>& poses, uint64_t seed) : seed_(seed), ground_(poses) {
    HostRandom random(seed * 0xD1B54A32D192ED03ull + 5);
    // Path samples every ~2 m, for clearance checks.
    std::vector<Eigen::Vector2d> path;
    for (const auto& pose : poses) {
      const Eigen::Vector2d p(pose(0, 3), pose(2, 3));
      if (path.empty() || (p - path.back()).norm() > 2.0) path.push_back(p);
    }
    // Extend the path a little before the start and after the end, so the first and last frames
    // also look down a built street.
    auto extend = [&](const Pose& pose, double direction) {
      const Eigen::Vector2d forward(pose(0, 2), pose(2, 2));
      const Eigen::Vector2d start(pose(0, 3), pose(2, 3));
      std::vector<Eigen::Vector2d> extra;
      for (double s = 4; s <= 80; s += 4) extra.push_back(start + direction * s * forward.normalized());
      return extra;
    };
    const auto before = extend(poses.front(), -1.0), after = extend(poses.back(), 1.0);
    std::vector<Eigen::Vector2d> all(before.rbegin(), before.rend());
    all.insert(all.end(), path.begin(), path.end());
    all.insert(all.end(), after.begin(), after.end());
    clearance_points_ = all;
    build_grid();
    // Objects every ~10 m of path on both sides.
    double since_last = 1e9;
    for (size_t i = 1; i < all.size(); ++i) {
      since_last += (all[i] - all[i - 1]).norm();
      along_ += (all[i] - all[i - 1]).norm();
      if (since_last < 9.0) continue;
      since_last = 0;
      const Eigen::Vector2d along = (all[i] - all[i - 1]).normalized();
      const Eigen::Vector2d across(along.y(), -along.x());  // to the right when looking along
      const double yaw = std::atan2(along.x(), along.y());
      for (double side : {-1.0, 1.0}) {
        if (random.uniform() < 0.85) {  // a building, sometimes a gap
          Box b;
          const double depth = random.uniform(6, 12), length = random.uniform(7, 14), height = random.uniform(5, 18);
          const double offset = random.uniform(7.5, 15) + depth / 2;
          place(b, all[i] + side * offset * across, yaw, depth / 2, height / 2, length / 2);
          b.colour = Eigen::Vector3d(random.uniform(0.35, 0.9), random.uniform(0.3, 0.8), random.uniform(0.25, 0.75));
          b.material = Material::kFacade;
          b.texture_seed = random.next();
          b.window_width = random.uniform(1.8, 3.2);
          b.window_height = random.uniform(2.6, 3.6);
          add_if_clear(b, 5.0);
        }
        if (random.uniform() < 0.5) {  // a pole by the road
          Box p;
          place(p, all[i] + side * random.uniform(5.0, 6.5) * across, yaw, 0.12, random.uniform(2.5, 4.0), 0.12);
          p.colour = Eigen::Vector3d(0.75, 0.75, 0.7) * random.uniform(0.5, 1.0);
          p.material = Material::kPole;
          add_if_clear(p, 3.5);
        }
        if (random.uniform() < 0.3) {  // a parked car
          Box c;
          place(c, all[i] + side * random.uniform(3.6, 4.4) * across + random.uniform(-3, 3) * along, yaw, 0.9, 0.75,
                2.1);
          c.colour = Eigen::Vector3d(random.uniform(0.05, 0.9), random.uniform(0.05, 0.9), random.uniform(0.05, 0.9));
          c.material = Material::kCar;
          c.texture_seed = random.next();
          add_if_clear(c, 2.5);
        }
      }
    }
  }

  // The colour seen from frame `frame` along a ray (origin and unit direction in world coordinates).
  Eigen::Vector3d trace(size_t frame, const Eigen::Vector3d& origin, const Eigen::Vector3d& direction,
                        const std::vector<const Box*>& nearby) const {
    Hit hit;
    for (const Box* box : nearby) intersect(*box, origin, direction, hit);
    // The road, in front of whatever box the ray meets.
    if (const double t = ground_.intersect(frame, origin, direction, hit.distance); t < hit.distance) {
      hit.distance = t;
      const Eigen::Vector3d p = origin + t * direction;
      const double grain = fractal_noise(p.x() * 1.3, p.z() * 1.3, seed_ + 11);
      const double patches = value_noise(p.x() * 0.15, p.z() * 0.15, seed_ + 12);
      const double speckle = lattice(int64_t(std::floor(p.x() * 6)), int64_t(std::floor(p.z() * 6)), seed_ + 13);
      double grey = 0.22 + 0.22 * grain + 0.12 * patches + (speckle > 0.985 ? 0.35 : 0.0);
      // Painted dashes: sparse bright strips on a coarse lattice.
      const double cell_u = p.x() / 3.0, cell_v = p.z() / 6.0;
      const int64_t cu = int64_t(std::floor(cell_u)), cv = int64_t(std::floor(cell_v));
      if (lattice(cu, cv, seed_ + 14) > 0.93 && std::abs(cell_u - cu - 0.5) < 0.05 && cell_v - cv < 0.5) grey = 0.85;
      hit.colour = Eigen::Vector3d(grey, grey, grey * 0.97);
    }
    // Sky: a gradient with soft clouds; distance haze for everything else.
    const Eigen::Vector3d sky = sky_colour(direction);
    if (!std::isfinite(hit.distance)) return sky;
    const double haze = 1.0 - std::exp(-hit.distance / 140.0);
    return (1 - haze) * hit.colour + haze * sky;
  }

  // The eight corners of a box in world coordinates.
  static std::array<Eigen::Vector3d, 8> corners(const Box& b) {
    std::array<Eigen::Vector3d, 8> out;
    for (int i = 0; i < 8; ++i) {
      const double x = (i & 1 ? 1 : -1) * b.half.x(), y = (i & 2 ? 1 : -1) * b.half.y(), z = (i & 4 ? 1 : -1) * b.half.z();
      // Box frame to world: rotate by +yaw about y.
      out[i] = b.center + Eigen::Vector3d(b.cos_yaw * x + b.sin_yaw * z, y, -b.sin_yaw * x + b.cos_yaw * z);
    }
    return out;
  }

  // The boxes within `radius` of a point (culling per frame), each standing on the ground that
  // frame `frame` sees. Where KITTI's ground truth drifts in height (a loop closing, a car
  // standing), the road a box was placed beside is seen from later frames at another height:
  // placed once, boxes there floated metres above the road, or sank under it.
  std::vector<Box> boxes_near(size_t frame, const Eigen::Vector3d& point, double radius) const {
    std::vector<Box> out;
    for (const auto& box : boxes_) {
      const double dx = box.center.x() - point.x(), dz = box.center.z() - point.z();
      const double reach = radius + std::max(box.half.x(), box.half.z());
      if (dx * dx + dz * dz >= reach * reach) continue;
      out.push_back(box);
      out.back().center.y() = ground_.height(frame, box.center.x(), box.center.z()) - box.half.y();
    }
    return out;
  }

  // How many pairs of boxes placed from passes of the road more than kOtherPass apart stand in
  // each other.
  size_t overlapping_passes() const {
    size_t count = 0;
    for (size_t i = 0; i < boxes_.size(); ++i)
      for (size_t j = i + 1; j < boxes_.size(); ++j) {
        const double dx = boxes_[i].center.x() - boxes_[j].center.x(), dz = boxes_[i].center.z() - boxes_[j].center.z();
        if (dx * dx + dz * dz > kBoxCell * kBoxCell || std::abs(placed_at_[i] - placed_at_[j]) <= kOtherPass) continue;
        count += footprints_overlap(boxes_[i], boxes_[j]);
      }
    return count;
  }

  // How far the base of a box within `radius` of `point` lies above or below all of the ground
  // frame `frame` sees under its footprint (its centre and corners): 0 where every box touches it.
  double worst_footing(size_t frame, const Eigen::Vector3d& point, double radius) const {
    double worst = 0;
    for (const Box& box : boxes_near(frame, point, radius)) {
      const double base = box.center.y() + box.half.y();
      double low = ground_.height(frame, box.center.x(), box.center.z()), high = low;
      for (const auto& corner : corners(box)) {
        const double h = ground_.height(frame, corner.x(), corner.z());
        low = std::min(low, h), high = std::max(high, h);
      }
      worst = std::max({worst, low - base, base - high});
    }
    return worst;
  }

 private:
  // Puts a box at `ground` (x, z); its height (y) is set per frame, by boxes_near.
  static void place(Box& b, const Eigen::Vector2d& ground, double yaw, double half_across, double half_height,
                    double half_along) {
    b.center = Eigen::Vector3d(ground.x(), -half_height, ground.y());
    b.half = Eigen::Vector3d(half_across, half_height, half_along);
    b.yaw = yaw;
    b.cos_yaw = std::cos(yaw);
    b.sin_yaw = std::sin(yaw);
  }

  // Keeps a box only if no point of the path comes within `margin` of its footprint, and it does
  // not stand inside a box placed from another pass of the road (a trajectory that drives a street
  // twice, as KITTI's loops do, would line it with two sets of buildings through each other).
  void add_if_clear(const Box& b, double margin) {
    const double reach = std::max(b.half.x(), b.half.z()) + margin;
    const int cx = int(std::floor(b.center.x() / kCell)), cz = int(std::floor(b.center.z() / kCell));
    const int span = int(std::ceil(reach / kCell)) + 1;
    for (int gx = cx - span; gx <= cx + span; ++gx)
      for (int gz = cz - span; gz <= cz + span; ++gz) {
        auto found = grid_.find(key(gx, gz));
        if (found == grid_.end()) continue;
        for (size_t index : found->second) {
          const Eigen::Vector2d& p = clearance_points_[index];
          // The point in the box's frame: inside the footprint grown by `margin` means too close.
          const double dx = p.x() - b.center.x(), dz = p.y() - b.center.z();
          const double across = b.cos_yaw * dx - b.sin_yaw * dz, along = b.sin_yaw * dx + b.cos_yaw * dz;
          if (std::abs(across) < b.half.x() + margin && std::abs(along) < b.half.z() + margin) return;
        }
      }
    const int bx = int(std::floor(b.center.x() / kBoxCell)), bz = int(std::floor(b.center.z() / kBoxCell));
    for (int gx = bx - 1; gx <= bx + 1; ++gx)
      for (int gz = bz - 1; gz <= bz + 1; ++gz) {
        auto found = box_grid_.find(key(gx, gz));
        if (found == box_grid_.end()) continue;
        for (size_t index : found->second)
          if (std::abs(placed_at_[index] - along_) > kOtherPass && footprints_overlap(boxes_[index], b)) return;
      }
    box_grid_[key(bx, bz)].push_back(boxes_.size());
    placed_at_.push_back(along_);
    boxes_.push_back(b);
  }

  // Whether two boxes' footprints (rectangles in x, z) intersect: no separating axis among their edges.
  static bool footprints_overlap(const Box& a, const Box& b) {
    auto axes = [](const Box& box) {
      return std::array<Eigen::Vector2d, 2>{Eigen::Vector2d(box.cos_yaw, -box.sin_yaw), Eigen::Vector2d(box.sin_yaw, box.cos_yaw)};
    };
    const auto axes_a = axes(a), axes_b = axes(b);
    const Eigen::Vector2d d(b.center.x() - a.center.x(), b.center.z() - a.center.z());
    for (const auto& axis : {axes_a[0], axes_a[1], axes_b[0], axes_b[1]}) {
      const double reach_a = a.half.x() * std::abs(axis.dot(axes_a[0])) + a.half.z() * std::abs(axis.dot(axes_a[1]));
      const double reach_b = b.half.x() * std::abs(axis.dot(axes_b[0])) + b.half.z() * std::abs(axis.dot(axes_b[1]));
      if (std::abs(axis.dot(d)) >= reach_a + reach_b) return false;
    }
    return true;
  }

  static int64_t key(int gx, int gz) { return (int64_t(gx) << 32) ^ int64_t(uint32_t(gz)); }
  void build_grid() {
    for (size_t i = 0; i < clearance_points_.size(); ++i)
      grid_[key(int(std::floor(clearance_points_[i].x() / kCell)), int(std::floor(clearance_points_[i].y() / kCell)))]
          .push_back(i);
  }

  void intersect(const Box& b, const Eigen::Vector3d& origin, const Eigen::Vector3d& direction, Hit& hit) const {
    // Into the box's frame: rotate by -yaw about y. Box axes: x across, y height, z along.
    const Eigen::Vector3d o = origin - b.center;
    const Eigen::Vector3d lo(b.cos_yaw * o.x() - b.sin_yaw * o.z(), o.y(), b.sin_yaw * o.x() + b.cos_yaw * o.z());
    const Eigen::Vector3d ld(b.cos_yaw * direction.x() - b.sin_yaw * direction.z(), direction.y(),
                             b.sin_yaw * direction.x() + b.cos_yaw * direction.z());
    double near = -INFINITY, far = INFINITY;
    int axis = -1;
    for (int k = 0; k < 3; ++k) {
      if (std::abs(ld[k]) < 1e-12) {
        if (std::abs(lo[k]) > b.half[k]) return;
        continue;
      }
      double t1 = (-b.half[k] - lo[k]) / ld[k], t2 = (b.half[k] - lo[k]) / ld[k];
      if (t1 > t2) std::swap(t1, t2);
      if (t1 > near) {
        near = t1;
        axis = k;
      }
      far = std::min(far, t2);
      if (near > far) return;
    }
    if (near <= 1e-3 || near >= hit.distance || axis < 0) return;
    hit.distance = near;
    const Eigen::Vector3d p = lo + near * ld;  // in the box's frame
    // Face shading: a fixed sun, so each side of a box has its own brightness.
    static const double kShade[3] = {0.75, 1.0, 0.9};
    const double shade = kShade[axis] * (ld[axis] > 0 ? 0.85 : 1.0);
    Eigen::Vector3d colour = b.colour;
    if (b.material == Material::kFacade && axis != 1) {
      // Facade coordinates: u along the face, v up from the ground.
      const double u = (axis == 0 ? p.z() : p.x()) + b.half[axis == 0 ? 2 : 0];
      const double v = b.half.y() - p.y();
      const double wu = u / b.window_width, wv = v / b.window_height;
      const double fu = wu - std::floor(wu), fv = wv - std::floor(wv);
      const bool window = v > 1.0 && fu > 0.2 && fu < 0.8 && fv > 0.25 && fv < 0.75;
      const double lit = lattice(int64_t(std::floor(wu)), int64_t(std::floor(wv)), b.texture_seed);
      const double grain = 0.8 + 0.4 * fractal_noise(u * 2.0, v * 2.0, b.texture_seed);
      colour = window ? Eigen::Vector3d(0.15, 0.2, 0.28) * (0.6 + 0.8 * lit) : b.colour * grain;
    } else if (b.material == Material::kCar) {
      const double v = b.half.y() - p.y();
      if (v > 0.9 && axis != 1) colour = Eigen::Vector3d(0.1, 0.12, 0.15);  // windows
    }
    hit.colour = colour * shade;
  }

  Eigen::Vector3d sky_colour(const Eigen::Vector3d& direction) const {
    const double up = clamp(-direction.y(), 0.0, 1.0);
    const Eigen::Vector3d horizon(0.78, 0.84, 0.9), zenith(0.35, 0.55, 0.85);
    Eigen::Vector3d sky = (1 - up) * horizon + up * zenith;
    const double azimuth = std::atan2(direction.x(), direction.z());
    const double cloud = fractal_noise(azimuth * 6.0, up * 12.0, seed_ + 21);
    if (cloud > 0.55) sky = sky * (1 - (cloud - 0.55)) + Eigen::Vector3d(1, 1, 1) * (cloud - 0.55);
    return sky;
  }

  static constexpr double kCell = 20.0;
  uint64_t seed_;
  Ground ground_;
  std::vector<Box> boxes_;
  std::vector<Eigen::Vector2d> clearance_points_;
  std::unordered_map<int64_t, std::vector<size_t>> grid_;
  // Boxes by 40 m cell (wider than any box's reach), and the distance along the path each was placed from.
  static constexpr double kBoxCell = 40.0, kOtherPass = 60.0;
  std::unordered_map<int64_t, std::vector<size_t>> box_grid_;
  std::vector<double> placed_at_;
  double along_ = 0;
};

void write_text(const fs::path& path, const std::string& text) { write_file(path.string(), text, "dataset file"); }

}  // namespace

Eigen::Matrix<double, 3, 4> kitti_projection(int width, int height) {
  // KITTI 00's P2 at 1241x376: fx = fy = 718.856, cx = 607.1928, cy = 185.2157, baseline term 45.38608.
  const double sx = width / 1241.0, sy = height / 376.0;
  Eigen::Matrix<double, 3, 4> p = Eigen::Matrix<double, 3, 4>::Zero();
  p(0, 0) = 718.856 * sx;
  p(1, 1) = 718.856 * sy;
  p(0, 2) = 607.1928 * sx;
  p(1, 2) = 185.2157 * sy;
  p(2, 2) = 1;
  p(0, 3) = 45.38608 * sx;
  p(1, 3) = -0.1130887 * sy;
  p(2, 3) = 0.003779761;
  return p;
}

namespace {

// Frame `index` of a sequence, seen from `pose` through `projection`, with ss x ss rays a pixel.
cv::Mat render_frame(const Street& street, const Pose& pose, size_t index, int width, int height,
                     const Eigen::Matrix<double, 3, 4>& projection, int ss) {
  const double fx = projection(0, 0), fy = projection(1, 1), cx = projection(0, 2), cy = projection(1, 2);
  const Eigen::Matrix3d r = pose.topLeftCorner<3, 3>();
  const Eigen::Vector3d origin = pose.topRightCorner<3, 1>();
  // Bin the nearby boxes into screen tiles by their projected bounds, so each ray tests only
  // the few boxes that can cover its pixel.
  const auto nearby = street.boxes_near(index, origin, 160.0);
  constexpr int kTile = 16;
  const int tiles_x = (width + kTile - 1) / kTile, tiles_y = (height + kTile - 1) / kTile;
  std::vector<std::vector<const Box*>> tiles(size_t(tiles_x) * tiles_y);
  for (const Box& box : nearby) {
    double u0 = INFINITY, u1 = -INFINITY, v0 = INFINITY, v1 = -INFINITY;
    int in_front = 0;
    bool straddles = false;
    for (const auto& corner : Street::corners(box)) {
      const Eigen::Vector3d c = r.transpose() * (corner - origin);
      if (c.z() < 0.05) {
        straddles = true;
        continue;
      }
      ++in_front;
      u0 = std::min(u0, fx * c.x() / c.z() + cx);
      u1 = std::max(u1, fx * c.x() / c.z() + cx);
      v0 = std::min(v0, fy * c.y() / c.z() + cy);
      v1 = std::max(v1, fy * c.y() / c.z() + cy);
    }
    if (in_front == 0) continue;  // wholly behind the camera
    if (straddles) u0 = v0 = -INFINITY, u1 = v1 = INFINITY;  // partly behind: anywhere on screen
    const int tx0 = std::max(0, int(std::floor(u0 - 1)) / kTile), tx1 = std::min(tiles_x - 1, int(std::min(u1 + 1, 1e6)) / kTile);
    const int ty0 = std::max(0, int(std::floor(v0 - 1)) / kTile), ty1 = std::min(tiles_y - 1, int(std::min(v1 + 1, 1e6)) / kTile);
    if (u1 < 0 || v1 < 0 || u0 > width || v0 > height) continue;
    for (int ty = ty0; ty <= ty1; ++ty)
      for (int tx = tx0; tx <= tx1; ++tx) tiles[size_t(ty) * tiles_x + tx].push_back(&box);
  }
  cv::Mat image(height, width, CV_8UC3);
  for (int v = 0; v < height; ++v)
    for (int u = 0; u < width; ++u) {
      const auto& candidates = tiles[size_t(v / kTile) * tiles_x + u / kTile];
      Eigen::Vector3d sum(0, 0, 0);
      for (int a = 0; a < ss; ++a)
        for (int b = 0; b < ss; ++b) {
          const double pu = u + (a + 0.5) / ss, pv = v + (b + 0.5) / ss;
          const Eigen::Vector3d direction = (r * Eigen::Vector3d((pu - cx) / fx, (pv - cy) / fy, 1.0)).normalized();
          sum += street.trace(index, origin, direction, candidates);
        }
      sum /= double(ss * ss);
      auto to_byte = [](double c) { return cv::saturate_cast<uint8_t>(std::lround(clamp(c, 0, 1) * 255)); };
      image.at<cv::Vec3b>(v, u) = cv::Vec3b(to_byte(sum.z()), to_byte(sum.y()), to_byte(sum.x()));  // BGR
    }
  return image;
}

// Beside the images, what a KITTI sequence has: times.txt, calib.txt and the poses.
void write_sequence_files(const fs::path& sequence, const std::string& root, const std::string& id,
                          const std::vector<Pose>& poses, const Eigen::Matrix<double, 3, 4>& projection) {
  std::string times;
  for (size_t i = 0; i < poses.size(); ++i) times += fmt::format("{:.6e}\n", i * 0.1);
  write_text(sequence / "times.txt", times);
  std::string calib;
  for (int camera = 0; camera < 4; ++camera) {
    Eigen::Matrix<double, 3, 4> p = projection;
    if (camera < 2) p.col(3).setZero();  // the grey cameras: cam0 is the reference
    calib += fmt::format("P{}:", camera);
    for (int k = 0; k < 12; ++k) calib += fmt::format(" {:.12e}", p(k / 4, k % 4));
    calib += "\n";
  }
  calib += "Tr: 1 0 0 0 0 1 0 0 0 0 1 0\n";
  write_text(sequence / "calib.txt", calib);
  write_poses_file((fs::path(root) / "poses" / (id + ".txt")).string(), poses);
}

}  // namespace

void render_sequence(const std::string& root, const std::string& id, const std::vector<Pose>& poses,
                     const RenderOptions& options) {
  if (options.width < 8 || options.height < 8) fail("render: image size {}x{} is too small", options.width, options.height);
  if (options.supersample < 0 || options.supersample > 4) fail("render: supersample must be 0 (auto) or 1..4");
  check_sequence_id(id);  // it names folders inside `root`: never a path out of it
  const fs::path sequence = fs::path(root) / "sequences" / id;
  const fs::path images = sequence / "image_2";
  fs::create_directories(images);
  for (const auto& entry : fs::directory_iterator(images))
    if (entry.path().extension() == ".png") fs::remove(entry.path());

  const Street street(poses, options.seed);
  const auto projection = kitti_projection(options.width, options.height);
  // Anti-aliasing where it is cheap; at KITTI's full size one ray per pixel keeps 1,000 frames
  // under a minute on two cores.
  const int ss = options.supersample ? options.supersample : (options.width * options.height <= 640 * 192 ? 2 : 1);

  std::atomic<size_t> next{0};
  std::atomic<bool> failed{false};
  std::string failure;
  std::mutex failure_mutex;
  auto worker = [&] {
    for (size_t i; (i = next++) < poses.size() && !failed;) {
      try {
        const cv::Mat image = render_frame(street, poses[i], i, options.width, options.height, projection, ss);
        const std::string path = (images / fmt::format("{:06d}.png", i)).string();
        write_image(path, image, "frame", false);  // a render can be made again: no fsync per frame
      } catch (const std::exception& error) {
        std::lock_guard<std::mutex> lock(failure_mutex);
        failure = error.what();
        failed = true;
      }
    }
  };
  const unsigned count = options.threads ? options.threads : std::max(1u, std::thread::hardware_concurrency());
  std::vector<std::thread> threads;
  for (unsigned t = 0; t < count; ++t) threads.emplace_back(worker);
  for (auto& thread : threads) thread.join();
  if (failed) fail("rendering sequence {}: {}", id, failure);

  write_sequence_files(sequence, root, id, poses, projection);
}

std::vector<double> object_footing_gaps(const std::vector<Pose>& poses, uint64_t seed, size_t every, double radius) {
  const Street street(poses, seed);
  std::vector<double> gaps;
  for (size_t i = 0; i < poses.size(); i += std::max<size_t>(every, 1))
    gaps.push_back(street.worst_footing(i, poses[i].topRightCorner<3, 1>(), radius));
  return gaps;
}

size_t objects_inside_other_passes(const std::vector<Pose>& poses, uint64_t seed) {
  return Street(poses, seed).overlapping_passes();
}

std::vector<double> camera_heights_above_road(const std::vector<Pose>& poses) {
  const Ground ground(poses);
  std::vector<double> heights;
  for (size_t i = 0; i < poses.size(); ++i)
    heights.push_back(ground.intersect(i, poses[i].topRightCorner<3, 1>(), Eigen::Vector3d(0, 1, 0), INFINITY));
  return heights;
}

}  // namespace magicvo
