#include "datasets/synth/street_probes.hpp"

#include <algorithm>
#include <cmath>

#include "datasets/synth/street.hpp"

namespace magicvo {

using namespace synth;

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

}  // namespace magicvo
