#pragma once
// What the parts of datasets/synth share (internal to it).
#include <algorithm>

namespace magicvo::synth {

constexpr double kCameraHeight = 1.65;  // KITTI's camera height above the road, metres

// min(max(v, lo), hi): unlike std::clamp, defined when lo > hi (it gives hi).
inline double clamp(double v, double lo, double hi) { return std::min(std::max(v, lo), hi); }

}  // namespace magicvo::synth
