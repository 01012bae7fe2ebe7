#pragma once
// Measurements of the rendered street, for the tests (tests/test_data.cpp): not part of what
// rendering offers, and kept out of datasets/synth.hpp.
#include <cstdint>
#include <vector>

#include "geometry/pose_geometry.hpp"

namespace magicvo {

// How far the objects stand off the road: for every `every`-th frame, the largest distance (m) by
// which the base of a building, pole or car within `radius` m of its camera lies above or below all
// of the ground that frame sees under its footprint (centre and corners); 0 where each touches the
// ground. The street is render_sequence's with this seed.
std::vector<double> object_footing_gaps(const std::vector<Pose>& poses, uint64_t seed, size_t every, double radius);

// How many pairs of objects placed from two passes of the road (more than 60 m of path apart)
// stand inside each other in render_sequence's street with this seed: 0, where a trajectory
// drives a street twice, as KITTI's loops do, its second set of buildings gives way.
size_t objects_inside_other_passes(const std::vector<Pose>& poses, uint64_t seed);

}  // namespace magicvo
