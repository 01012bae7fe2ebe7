#include "metrics/kitti_metrics.hpp"

#include <nlohmann/json.hpp>

#include <Eigen/Geometry>
#include <cmath>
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

}  // namespace

OdometryErrors evaluate_odometry(const std::vector<Pose>& gt, const std::vector<Pose>& est, Alignment alignment) {
  if (gt.size() != est.size())
    fail("odometry errors: the ground truth has {} poses, the estimate {}: one estimate per frame is needed", gt.size(),
         est.size());
  if (gt.size() < 2) fail("odometry errors: at least two poses are needed");
  OdometryErrors out;
  out.frames = gt.size();
  out.alignment = alignment;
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

  // ATE: positions, after aligning the estimate to the ground truth when asked (Umeyama).
  Eigen::Matrix3Xd est_positions(3, est.size()), gt_positions(3, gt.size());
  for (size_t i = 0; i < gt.size(); ++i) {
    est_positions.col(i) = est[i].topRightCorner<3, 1>();
    gt_positions.col(i) = gt[i].topRightCorner<3, 1>();
  }
  if (alignment == Alignment::kSimilarity) {
    // Sim(3) against a trajectory that does not move scales the estimate to a point: ATE 0 m, a
    // perfect score for any estimate (and a static estimate divides by zero). 1 mm of RMS spread
    // is far below any camera motion the metrics are for.
    const auto spread = [](const Eigen::Matrix3Xd& p) {
      return std::sqrt((p.colwise() - p.rowwise().mean()).colwise().squaredNorm().mean());
    };
    const double gt_spread = spread(gt_positions), est_spread = spread(est_positions);
    if (gt_spread < 1e-3 || est_spread < 1e-3)
      fail("ATE with Sim(3) alignment: the {} does not move (its positions spread {:.2g} m about their mean), so the "
           "scale is undefined and the ATE would read 0; use SE(3) or no alignment",
           gt_spread < 1e-3 ? "ground truth" : "estimate", gt_spread < 1e-3 ? gt_spread : est_spread);
  }
  if (alignment != Alignment::kNone) {
    const Eigen::Matrix4d transform = Eigen::umeyama(est_positions, gt_positions, alignment == Alignment::kSimilarity);
    est_positions = (transform.topLeftCorner<3, 3>() * est_positions).colwise() + transform.topRightCorner<3, 1>();
  }
  out.ate_m = std::sqrt((est_positions - gt_positions).colwise().squaredNorm().mean());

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
                               {"ate_alignment", name_of(e.alignment)},
                               {"segments", e.segments},
                               {"frames", e.frames},
                               {"frame_t_error_m", e.frame_t_error_m},
                               {"frame_r_error_deg", e.frame_r_error_deg},
                               {"per_length", per_length}};
  return json.dump();
}

}  // namespace magicvo
