#pragma once
// Philox4x32-10 (Salmon et al., "Parallel random numbers: as easy as 1, 2, 3", SC 2011), the
// counter-based generator behind dropout. The host copy here and kernels/dropout.cl compute the
// same bits: element i of a draw at (seed, offset) uses counter offset + i/4, word i%4.
#include <array>
#include <cstdint>

namespace magicvo {

inline std::array<uint32_t, 4> philox4x32_10(std::array<uint32_t, 4> counter, std::array<uint32_t, 2> key) {
  constexpr uint32_t kM0 = 0xD2511F53u, kM1 = 0xCD9E8D57u, kW0 = 0x9E3779B9u, kW1 = 0xBB67AE85u;
  for (int round = 0; round < 10; ++round) {
    if (round > 0) {
      key[0] += kW0;
      key[1] += kW1;
    }
    const uint64_t p0 = uint64_t(kM0) * counter[0], p1 = uint64_t(kM1) * counter[2];
    counter = {uint32_t(p1 >> 32) ^ counter[1] ^ key[0], uint32_t(p1), uint32_t(p0 >> 32) ^ counter[3] ^ key[1],
               uint32_t(p0)};
  }
  return counter;
}

// The uniform in [0, 1) that element `index` of a draw at (seed, offset) gets: 24 bits, so float
// and double kernels keep exactly the same elements.
inline float philox_uniform(uint64_t seed, uint64_t offset, uint64_t index) {
  const uint64_t block = offset + index / 4;
  const auto words = philox4x32_10({uint32_t(block), uint32_t(block >> 32), 0u, 0u}, {uint32_t(seed), uint32_t(seed >> 32)});
  return float(words[index % 4] >> 8) * (1.0f / 16777216.0f);
}

// The stream of random draws of a run: a seed and how far into it the run has gone. Saved in
// checkpoints; a resumed run continues from the same (seed, offset) and sees the same masks.
struct RandomStream {
  uint64_t seed = 0;
  uint64_t offset = 0;  // in Philox blocks of four 32-bit words

  // The offset at which a draw of `count` elements starts; advances past it.
  uint64_t reserve(uint64_t count) {
    const uint64_t start = offset;
    offset += (count + 3) / 4;
    return start;
  }
};

}  // namespace magicvo
