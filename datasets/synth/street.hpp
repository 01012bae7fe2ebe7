#pragma once
// The street that datasets/synth renders (internal to it): procedural textures, the ground under
// the road (Terrain, Ground) and the buildings, poles and parked cars beside it (Street), each a
// pure function of the trajectory and the seed. render.cpp casts rays into it; street_probes.cpp
// measures it for the tests.
#include <Eigen/Core>

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdint>
#include <unordered_map>
#include <vector>

#include "core/math.hpp"
#include "core/random.hpp"
#include "datasets/synth.hpp"
#include "datasets/synth/common.hpp"

namespace magicvo::synth {

// A hash of integer lattice coordinates to [0, 1), for procedural textures.
inline double lattice(int64_t a, int64_t b, uint64_t seed) {
  uint64_t h = seed ^ (uint64_t(a) * 0x9E3779B97F4A7C15ull) ^ (uint64_t(b) * 0xC2B2AE3D27D4EB4Full);
  h ^= h >> 33;
  h *= 0xFF51AFD7ED558CCDull;
  h ^= h >> 33;
  h *= 0xC4CEB9FE1A85EC53ull;
  h ^= h >> 33;
  return double(h >> 11) * (1.0 / 9007199254740992.0);
}

// Smooth value noise in [0, 1).
inline double value_noise(double u, double v, uint64_t seed) {
  const double fu = std::floor(u), fv = std::floor(v);
  const int64_t iu = int64_t(fu), iv = int64_t(fv);
  double tu = u - fu, tv = v - fv;
  tu = tu * tu * (3 - 2 * tu);
  tv = tv * tv * (3 - 2 * tv);
  const double a = lattice(iu, iv, seed), b = lattice(iu + 1, iv, seed), c = lattice(iu, iv + 1, seed),
               d = lattice(iu + 1, iv + 1, seed);
  return (a * (1 - tu) + b * tu) * (1 - tv) + (c * (1 - tu) + d * tu) * tv;
}

inline double fractal_noise(double u, double v, uint64_t seed) {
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

}  // namespace magicvo::synth
