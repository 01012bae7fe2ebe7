// Model-level kernels: the pose head's output standardisation and the pose loss
// of the paper's equation 5.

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
