#pragma once
// Host-side random numbers with results fixed by the seed on every platform and standard library
// (std::uniform_real_distribution is not), for parameter initialisation and test data.
#include <cmath>
#include <cstdint>
#include <random>

namespace magicvo {

class HostRandom {
 public:
  explicit HostRandom(uint64_t seed) : engine_(seed) {}
  // Uniform in [0, 1) from the top 53 bits of one draw.
  double uniform() { return static_cast<double>(engine_() >> 11) * (1.0 / 9007199254740992.0); }
  double uniform(double low, double high) { return low + (high - low) * uniform(); }
  uint64_t next() { return engine_(); }
  // Standard normal by Box-Muller (one value per two uniforms, so the sequence is fixed by the seed).
  double normal() {
    const double u1 = 1.0 - uniform(), u2 = uniform();  // u1 in (0, 1]
    return std::sqrt(-2.0 * std::log(u1)) * std::cos(6.283185307179586 * u2);
  }
  // Uniform integer in [0, bound), without modulo bias.
  uint64_t below(uint64_t bound) {
    const uint64_t limit = UINT64_MAX - UINT64_MAX % bound;
    uint64_t value;
    do value = engine_();
    while (value >= limit);
    return value % bound;
  }

 private:
  std::mt19937_64 engine_;
};

}  // namespace magicvo
