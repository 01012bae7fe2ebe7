#pragma once
// Odometry errors exactly as the KITTI benchmark's development kit computes them
// (devkit/cpp/evaluate_odometry.cpp): for segment lengths 100, 200, ..., 800 m measured along the
// ground truth, from first frames every 10 frames, the segment ends at the first frame whose
// distance exceeds start + length; the error pose is inv(inv(E_f) E_l) (inv(G_f) G_l); its
// rotation error acos(clamp((trace - 1) / 2)) and translation error |t| are each divided by the
// nominal length; t_rel and r_rel are means over every segment of every length together (not a
// mean of per-length means), reported in % and degrees per 100 m. Also the absolute trajectory
// error and the per-frame relative error (kitti-odom-eval's RPE). Every figure is of the estimate
// after the chosen alignment, as kitti-odom-eval (Zhan et al., eval_odom.py) aligns it.
#include <string>
#include <vector>

#include "core/enum_names.hpp"
#include "geometry/pose_geometry.hpp"

namespace magicvo {

struct SegmentError {
  size_t first_frame = 0, last_frame = 0;
  double length = 0;            // nominal, metres
  double rotation_error = 0;    // radians per metre
  double translation_error = 0; // metres per metre
};

// How the estimate is fitted to the ground truth before it is scored, kitti-odom-eval's choices:
//   none   the poses as given (evo_ape's default; the devkit's t_rel and r_rel know no other);
//   scale  both trajectories from their first pose, the estimate's positions times the least-squares
//          scale s = sum(x . y) / sum(x . x) (the self-supervised protocol);
//   6dof   both from their first pose, the estimate moved by the rigid fit of its positions
//          (Umeyama; evo_ape --align);
//   7dof   as 6dof with the scale too (Sim(3); evo_ape --align --correct_scale).
enum class Alignment { kNone, kScale, kRigid, kSimilarity };
inline constexpr EnumNames<Alignment, 4> kAlignmentNames{{{Alignment::kNone, "none"},
                                                          {Alignment::kScale, "scale"},
                                                          {Alignment::kRigid, "6dof"},
                                                          {Alignment::kSimilarity, "7dof"}}};
constexpr const auto& enum_names(Alignment) { return kAlignmentNames; }

struct OdometryErrors {
  double t_rel_percent = 0;       // mean translation error over all segments, %
  double r_rel_deg_per_100m = 0;  // mean rotation error over all segments, degrees per 100 m
  size_t segments = 0;
  std::vector<SegmentError> segment_errors;
  // Per nominal length: (length, mean t %, mean r deg/100 m, segments), for plots.
  struct PerLength {
    double length, t_percent, r_deg_per_100m;
    size_t segments;
  };
  std::vector<PerLength> per_length;
  double ate_m = 0;               // RMSE of positions
  Alignment alignment = Alignment::kNone;  // of the estimate, before every figure here
  double scale = 1;               // the alignment's scale (1 for none and 6dof)
  double frame_t_error_m = 0;     // mean |translation error| of consecutive-frame relative poses
  double frame_r_error_deg = 0;   // mean rotation angle error of consecutive-frame relative poses
  size_t frames = 0;
};

// The estimate fitted to the ground truth by `alignment`, and the ground truth it is then compared
// with (from its first pose, for every alignment but none). Throws where the fit is undefined: a
// scale against a ground truth that does not move.
struct AlignedTrajectories {
  std::vector<Pose> ground_truth, estimate;
  double scale = 1;
};
AlignedTrajectories align_trajectories(const std::vector<Pose>& ground_truth, const std::vector<Pose>& estimate,
                                       Alignment alignment);

// Throws when the trajectories differ in length or have fewer than two poses.
OdometryErrors evaluate_odometry(const std::vector<Pose>& ground_truth, const std::vector<Pose>& estimate,
                                 Alignment alignment = Alignment::kNone);

// The errors of several sequences together, the devkit's way: segment means over the union of
// their segments (a long sequence weighs more), ATE as the RMSE over all their frames, per-frame
// errors over all their frames.
OdometryErrors combine(const std::vector<OdometryErrors>& sequences);

// The other mean papers report: each figure the plain mean of the sequences' own (t_rel and r_rel
// over the sequences that have a segment; the ATE and per-frame errors over all). The MagicVO
// paper does not say which of the two its "mean" is. Its segments are the sequences' total; it has
// no per-length table.
OdometryErrors mean_of_sequences(const std::vector<OdometryErrors>& sequences);


// {"t_rel_percent": ..., "r_rel_deg_per_100m": ..., "ate_m": ..., "segments": ..., ...}
// t_rel or r_rel as text with `decimals`, or "n/a" when the trajectory has no segment of 100 m or
// more (its rates are undefined, not zero).
std::string format_rate(double value, size_t segments, int decimals);
std::string errors_json(const OdometryErrors& errors);

}  // namespace magicvo
