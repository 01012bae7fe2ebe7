// Figures of a trajectory (trajectory_statistics): speeds, turning, the camera's place on the car
// and the body's attitude, to compare generated motion with KITTI's.
#include <algorithm>
#include <cmath>

#include "core/error.hpp"
#include "core/math.hpp"
#include "datasets/synth.hpp"

namespace magicvo {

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

}  // namespace magicvo
