#pragma once
// Host-side random numbers with results fixed by the seed on every platform and standard library
// (std::uniform_real_distribution is not), for parameter initialisation and test data.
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
