#include "metrics/kitti_metrics.hpp"

#include <nlohmann/json.hpp>

#include <Eigen/Geometry>
#include <cmath>
#include <limits>
#include <map>

#include "core/error.hpp"
#include "core/math.hpp"

namespace magicvo {

namespace {

constexpr double kLengths[] = {100, 200, 300, 400, 500, 600, 700, 800};
constexpr size_t kStepSize = 10;

long last_frame_from_segment_length(const std::vector<double>& distance, size_t first, double length) {
  for (size_t i = first; i < distance.size(); ++i)
    if (distance[i] > distance[first] + length) return long(i);
  return -1;
}

double rotation_error(const Pose& error) {
  const double d = 0.5 * (error(0, 0) + error(1, 1) + error(2, 2) - 1.0);
  return std::acos(std::max(std::min(d, 1.0), -1.0));
}

double translation_error(const Pose& error) { return error.topRightCorner<3, 1>().norm(); }

// Positions of a trajectory, one column a pose.
Eigen::Matrix3Xd positions(const std::vector<Pose>& poses) {
  Eigen::Matrix3Xd out(3, poses.size());
  for (size_t i = 0; i < poses.size(); ++i) out.col(i) = poses[i].topRightCorner<3, 1>();
  return out;
}

// RMS distance of positions from their mean.
double spread(const Eigen::Matrix3Xd& p) {
  return std::sqrt((p.colwise() - p.rowwise().mean()).colwise().squaredNorm().mean());
}

}  // namespace

AlignedTrajectories align_trajectories(const std::vector<Pose>& gt, const std::vector<Pose>& est, Alignment alignment) {
  AlignedTrajectories out{gt, est, 1.0};
  if (alignment == Alignment::kNone || gt.empty()) return out;
  // kitti-odom-eval first expresses both trajectories from their first pose (P_0^-1 P_i): the
  // scale fit depends on the origin; the rigid and similarity fits do not, nor do t_rel and r_rel.
  const Pose gt_first = gt.front().inverse(), est_first = est.front().inverse();
  for (size_t i = 0; i < gt.size(); ++i) {
    out.ground_truth[i] = gt_first * gt[i];
    out.estimate[i] = est_first * est[i];
  }
  const Eigen::Matrix3Xd x = positions(out.estimate), y = positions(out.ground_truth);
  // 1 mm of RMS spread is far below any camera motion the metrics are for.
  constexpr double kStill = 1e-3;
  const bool fits_scale = alignment == Alignment::kScale || alignment == Alignment::kSimilarity;
  if (fits_scale && spread(y) < kStill)
    // Fitted to a still trajectory, any estimate shrinks to a point: ATE 0 m, a perfect score.
    fail("alignment {}: the ground truth does not move (its positions spread {:.2g} m about their mean), so the scale "
         "is undefined and the errors would read 0; use 6dof or none",
         name_of(alignment), spread(y));
  // The fit x -> s R x + t.
  Eigen::Matrix3d rotation = Eigen::Matrix3d::Identity();
  Eigen::Vector3d translation = Eigen::Vector3d::Zero();
  if (alignment == Alignment::kScale) {
    // A still estimate stays still whatever the scale: its errors are those of any scale.
    const double xx = x.squaredNorm();
    if (xx > 0) out.scale = (x.array() * y.array()).sum() / xx;
  } else if (spread(x) < kStill) {
    // A still estimate under a rigid or similarity fit: every fit puts its positions at one point,
    // and the best point is the ground truth's centroid.
    translation = y.rowwise().mean() - x.rowwise().mean();
  } else {
    const Eigen::Matrix4d fit = Eigen::umeyama(x, y, alignment == Alignment::kSimilarity);
    // Umeyama's scale is the cube root of det(sR) (det R = 1); the fit of positions that do not
    // correlate at all may be 0, and then no rotation is defined (nor needed: the positions meet).
    if (alignment == Alignment::kSimilarity) out.scale = std::cbrt(fit.topLeftCorner<3, 3>().determinant());
    if (out.scale > 0) rotation = fit.topLeftCorner<3, 3>() / out.scale;
    translation = fit.topRightCorner<3, 1>();
  }
  // [sR t] P with the scale on the position only: the position moves by the fit, the rotation
  // turns with R (kitti-odom-eval's align_transformation @ pose, after the scale).
  for (auto& pose : out.estimate) {
    pose.topRightCorner<3, 1>() = out.scale * (rotation * pose.topRightCorner<3, 1>()) + translation;
    pose.topLeftCorner<3, 3>() = (rotation * pose.topLeftCorner<3, 3>()).eval();
  }
  return out;
}

OdometryErrors evaluate_odometry(const std::vector<Pose>& given_gt, const std::vector<Pose>& given_est,
                                 Alignment alignment) {
  if (given_gt.size() != given_est.size())
    fail("odometry errors: the ground truth has {} poses, the estimate {}: one estimate per frame is needed",
         given_gt.size(), given_est.size());
  if (given_gt.size() < 2) fail("odometry errors: at least two poses are needed");
  const AlignedTrajectories aligned = align_trajectories(given_gt, given_est, alignment);
  const std::vector<Pose>& gt = aligned.ground_truth;
  const std::vector<Pose>& est = aligned.estimate;
  OdometryErrors out;
  out.frames = gt.size();
  out.alignment = alignment;
  out.scale = aligned.scale;
  const std::vector<double> distance = trajectory_distances(gt);
  for (size_t first = 0; first < gt.size(); first += kStepSize)
    for (double length : kLengths) {
      const long last = last_frame_from_segment_length(distance, first, length);
      if (last < 0) continue;
      // General 4x4 inverses, as the devkit's Matrix::inv: the files' rotations are a little off
      // orthonormal, and a transpose would then report errors for identical trajectories.
      const Pose delta_gt = gt[first].inverse() * gt[size_t(last)];
      const Pose delta_est = est[first].inverse() * est[size_t(last)];
      const Pose error = delta_est.inverse() * delta_gt;
      out.segment_errors.push_back(
          {first, size_t(last), length, rotation_error(error) / length, translation_error(error) / length});
    }
  out.segments = out.segment_errors.size();
  std::map<double, OdometryErrors::PerLength> per_length;
  double t_sum = 0, r_sum = 0;
  for (const auto& e : out.segment_errors) {
    t_sum += e.translation_error;
    r_sum += e.rotation_error;
    auto& bucket = per_length.try_emplace(e.length, OdometryErrors::PerLength{e.length, 0, 0, 0}).first->second;
    bucket.t_percent += e.translation_error;
    bucket.r_deg_per_100m += e.rotation_error;
    ++bucket.segments;
  }
  if (out.segments > 0) {
    out.t_rel_percent = 100.0 * t_sum / out.segments;
    out.r_rel_deg_per_100m = 100.0 * (180.0 / kPi) * r_sum / out.segments;
  }
  for (auto& [length, bucket] : per_length) {
    bucket.t_percent = 100.0 * bucket.t_percent / bucket.segments;
    bucket.r_deg_per_100m = 100.0 * (180.0 / kPi) * bucket.r_deg_per_100m / bucket.segments;
    out.per_length.push_back(bucket);
  }

  out.ate_m = std::sqrt((positions(est) - positions(gt)).colwise().squaredNorm().mean());

  double frame_t = 0, frame_r = 0;
  for (size_t i = 1; i < gt.size(); ++i) {
    const Pose error = (est[i - 1].inverse() * est[i]).inverse() * (gt[i - 1].inverse() * gt[i]);
    frame_t += translation_error(error);
    frame_r += rotation_error(error);
  }
  out.frame_t_error_m = frame_t / double(gt.size() - 1);
  out.frame_r_error_deg = frame_r / double(gt.size() - 1) * 180.0 / kPi;
  return out;
}

OdometryErrors combine(const std::vector<OdometryErrors>& sequences) {
  OdometryErrors out;
  double t_sum = 0, r_sum = 0, squared = 0, frame_t = 0, frame_r = 0, pairs = 0;
  std::map<double, OdometryErrors::PerLength> per_length;
  for (const auto& s : sequences) {
    for (const auto& e : s.segment_errors) {
      out.segment_errors.push_back(e);
      t_sum += e.translation_error;
      r_sum += e.rotation_error;
    }
    for (const auto& p : s.per_length) {
      auto& bucket = per_length.try_emplace(p.length, OdometryErrors::PerLength{p.length, 0, 0, 0}).first->second;
      bucket.t_percent += p.t_percent * p.segments;
      bucket.r_deg_per_100m += p.r_deg_per_100m * p.segments;
      bucket.segments += p.segments;
    }
    squared += s.ate_m * s.ate_m * double(s.frames);
    frame_t += s.frame_t_error_m * double(s.frames - 1);
    frame_r += s.frame_r_error_deg * double(s.frames - 1);
    pairs += double(s.frames - 1);
    out.frames += s.frames;
    out.alignment = s.alignment;
  }
  out.scale = std::numeric_limits<double>::quiet_NaN();  // one per sequence, none for all
  out.segments = out.segment_errors.size();
  if (out.segments > 0) {
    out.t_rel_percent = 100.0 * t_sum / out.segments;
    out.r_rel_deg_per_100m = 100.0 * (180.0 / kPi) * r_sum / out.segments;
  }
  for (auto& [length, bucket] : per_length) {
    bucket.t_percent /= bucket.segments;
    bucket.r_deg_per_100m /= bucket.segments;
    out.per_length.push_back(bucket);
  }
  if (out.frames > 0) out.ate_m = std::sqrt(squared / double(out.frames));
  if (pairs > 0) {
    out.frame_t_error_m = frame_t / pairs;
    out.frame_r_error_deg = frame_r / pairs;
  }
  return out;
}

OdometryErrors mean_of_sequences(const std::vector<OdometryErrors>& sequences) {
  OdometryErrors out;
  size_t with_segments = 0;
  for (const auto& s : sequences) {
    if (s.segments > 0) {
      out.t_rel_percent += s.t_rel_percent;
      out.r_rel_deg_per_100m += s.r_rel_deg_per_100m;
      ++with_segments;
    }
    out.ate_m += s.ate_m;
    out.frame_t_error_m += s.frame_t_error_m;
    out.frame_r_error_deg += s.frame_r_error_deg;
    out.segments += s.segments;
    out.frames += s.frames;
    out.alignment = s.alignment;
  }
  if (with_segments > 0) {
    out.t_rel_percent /= double(with_segments);
    out.r_rel_deg_per_100m /= double(with_segments);
  }
  out.scale = std::numeric_limits<double>::quiet_NaN();
  if (!sequences.empty()) {
    const double n = double(sequences.size());
    out.ate_m /= n, out.frame_t_error_m /= n, out.frame_r_error_deg /= n;
  }
  return out;
}

std::string format_rate(double value, size_t segments, int decimals) {
  return segments == 0 ? std::string("n/a") : fmt::format("{:.{}f}", value, decimals);
}

std::string errors_json(const OdometryErrors& e) {
  nlohmann::json per_length = nlohmann::json::array();
  for (const auto& p : e.per_length)
    per_length.push_back({{"length_m", p.length}, {"t_percent", p.t_percent}, {"r_deg_per_100m", p.r_deg_per_100m},
                          {"segments", p.segments}});
  // Without a segment the rates are undefined: null, not 0.
  const nlohmann::json t_rel = e.segments ? nlohmann::json(e.t_rel_percent) : nlohmann::json(nullptr);
  const nlohmann::json r_rel = e.segments ? nlohmann::json(e.r_rel_deg_per_100m) : nlohmann::json(nullptr);
  const nlohmann::json json = {{"t_rel_percent", t_rel},
                               {"r_rel_deg_per_100m", r_rel},
                               {"ate_m", e.ate_m},
                               {"alignment", name_of(e.alignment)},
                               {"scale", std::isfinite(e.scale) ? nlohmann::json(e.scale) : nlohmann::json(nullptr)},
                               {"segments", e.segments},
                               {"frames", e.frames},
                               {"frame_t_error_m", e.frame_t_error_m},
                               {"frame_r_error_deg", e.frame_r_error_deg},
                               {"per_length", per_length}};
  return json.dump();
}

}  // namespace magicvo
