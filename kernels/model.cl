// Model-level kernels: frame-pair stacking, the pose head's output standardisation and the pose loss
// of the paper's equation 5.

// frames (B, T+1, C, H*W) -> pairs (B*T, 2C, H*W): pair (b, t) holds frame t's channels, then frame t+1's.
kernel void stack_pairs(const int batch, const int steps, const int channels, const int area,
                        global const real* frames, const int frames_offset, global real* pairs,
                        const int pairs_offset) {
  const int p = get_global_id(0);  // position within the plane
  const int c = get_global_id(1);  // output channel, 0 .. 2C-1
  const int n = get_global_id(2);  // pair index b*T + t
  if (p >= area) return;
  const int b = n / steps, t = n - (n / steps) * steps;
  const int frame = t + (c >= channels ? 1 : 0), source_channel = c % channels;
  pairs[pairs_offset + (n * 2 * channels + c) * area + p] =
      frames[frames_offset + ((b * (steps + 1) + frame) * channels + source_channel) * area + p];
}

// Per pair n: loss_terms[n] = |t_hat - t|^2 + w |phi_hat - phi|^2 (pose = x, y, z, then 3 angles),
// and dpose = d(mean over pairs)/d pose = 2 (pose - target) * (1 or w) / mean_pairs (the pairs of the
// global batch: in data-parallel training a process holds some of them).
kernel void pose_loss(const int pairs, const int mean_pairs, const real rotation_weight, global const real* pose, const int pose_offset,
                      global const real* target, const int target_offset, global real* loss_terms,
                      const int loss_offset, global real* dpose, const int dpose_offset) {
  const int n = get_global_id(0);
  if (n >= pairs) return;
  real translation = 0, rotation = 0;
  for (int k = 0; k < 6; ++k) {
    const real difference = pose[pose_offset + n * 6 + k] - target[target_offset + n * 6 + k];
    const real weight = k < 3 ? (real)1 : rotation_weight;
    if (k < 3)
      translation += difference * difference;
    else
      rotation += difference * difference;
    dpose[dpose_offset + n * 6 + k] = (real)2 * difference * weight / (real)mean_pairs;
  }
  loss_terms[loss_offset + n] = translation + rotation_weight * rotation;
}

// The head's fixed output affine, per pose component k: x[n, k] = x[n, k] * scale[k] (+ shift[k] when
// add_shift). Forward maps standardised predictions to metres and radians; backward (add_shift = 0)
// scales the pose gradient back.
kernel void pose_affine(const int pairs, global real* x, const int x_offset, global const real* scale,
                        const int scale_offset, global const real* shift, const int shift_offset,
                        const int add_shift) {
  const int i = get_global_id(0);
  if (i >= pairs * 6) return;
  const int k = i % 6;
  const real value = x[x_offset + i] * scale[scale_offset + k];
  x[x_offset + i] = add_shift ? value + shift[shift_offset + k] : value;
}
