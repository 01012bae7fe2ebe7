// Inverted dropout driven by Philox4x32-10 (the same bits as lib/core/philox.hpp): element i of a
// draw at (seed, offset) keeps its value, scaled by 1/(1-p), when its uniform u >= p, else is 0.
// The backward pass regenerates the same mask from the same (seed, offset): nothing is stored.

inline uint4 philox4x32_10(uint4 counter, uint2 key) {
  const uint M0 = 0xD2511F53u, M1 = 0xCD9E8D57u, W0 = 0x9E3779B9u, W1 = 0xBB67AE85u;
  for (int round = 0; round < 10; ++round) {
    if (round > 0) {
      key.x += W0;
      key.y += W1;
    }
    const uint hi0 = mul_hi(M0, counter.x), lo0 = M0 * counter.x;
    const uint hi1 = mul_hi(M1, counter.z), lo1 = M1 * counter.z;
    counter = (uint4)(hi1 ^ counter.y ^ key.x, lo1, hi0 ^ counter.w ^ key.y, lo0);
  }
  return counter;
}

inline float philox_uniform(const ulong seed, const ulong offset, const ulong index) {
  const ulong block = offset + index / 4;
  const uint4 words = philox4x32_10((uint4)((uint)block, (uint)(block >> 32), 0u, 0u), (uint2)((uint)seed, (uint)(seed >> 32)));
  const int lane = (int)(index % 4);
  const uint word = lane == 0 ? words.x : lane == 1 ? words.y : lane == 2 ? words.z : words.w;
  return (float)(word >> 8) * (1.0f / 16777216.0f);
}

// y = mask * x / (1 - p); also the backward pass, with dy in place of x (the same mask). Element i
// takes the draw's number first + i (first: where this process's windows start in the global batch).
kernel void dropout_apply(const int n, global const real* x, const int x_offset, global real* y, const int y_offset,
                          const real p, const ulong seed, const ulong offset, const ulong first) {
  const int i = get_global_id(0);
  if (i >= n) return;
  const real scale = (real)1 / ((real)1 - p);
  // The keep decision compares in float, so float and double builds keep the same elements.
  y[y_offset + i] = philox_uniform(seed, offset, first + (ulong)i) >= (float)p ? x[x_offset + i] * scale : (real)0;
}
