// Deterministic sums of squares of several tensors on one buffer x in one launch. Tensor k of
// `tensors` has groups first[k] .. first[k+1] - 1 (table[0 .. tensors]: first groups, counted from
// `first_group`, the launch's first), its offset in x table[tensors + 1 + 2k] and its size the
// next entry. Its group b of G sums the b-th of G equal contiguous blocks of it, read 16 elements
// at a time; its items' sums meet in a fixed-shape tree, and the host adds the per-group partial
// sums in order. The order depends only on the tensor's size, the group count and the device, so
// the same gradients give the same bits, in one launch or one per tensor.
//
// How an item walks its group's block is the one choice made per device type (-DITEM_CONTIGUOUS
// on CPU devices): on a GPU neighbouring items read neighbouring vectors (coalesced loads); on a
// CPU, where one thread runs a group's items one after the other, each item reads its own
// contiguous run, which streams at the memory's speed (measured by `magicvo bench memory`: 1.1 GB/s
// for one element per item at a grid stride, 11 for interleaved vectors, 15-23 contiguous, against
// the host's own 20).
#ifndef REDUCE_GROUP
#define REDUCE_GROUP 256
#endif

kernel __attribute__((reqd_work_group_size(REDUCE_GROUP, 1, 1))) void sum_squares(
    const int tensors, const int first_group, global const int* table, global const real* x, global real* partial,
    const int partial_offset) {
  local real scratch[REDUCE_GROUP];
  const int lid = get_local_id(0);
  const int g = first_group + get_group_id(0);
  int k = 0;
  while (k + 1 < tensors && table[k + 1] <= g) ++k;
  const int group_in_tensor = g - table[k], groups = table[k + 1] - table[k];
  const int n = table[tensors + 2 + 2 * k];
  global const real* base = x + table[tensors + 1 + 2 * k];
  const int vectors = n / 16;
  const int per_group = (vectors + groups - 1) / groups;
  const int begin = group_in_tensor * per_group;
  const int end = min(vectors, begin + per_group);
  real16 sum = 0;
#ifdef ITEM_CONTIGUOUS
  const int per_item = (per_group + REDUCE_GROUP - 1) / REDUCE_GROUP;
  const int item_end = min(end, begin + (lid + 1) * per_item);
  for (int i = begin + lid * per_item; i < item_end; ++i) {
    const real16 v = vload16(i, base);
    sum += v * v;
  }
#else
  for (int i = begin + lid; i < end; i += REDUCE_GROUP) {
    const real16 v = vload16(i, base);
    sum += v * v;
  }
#endif
  real s = sum_lanes16(sum);
  if (group_in_tensor == 0)  // the last n % 16 elements
    for (int i = vectors * 16 + lid; i < n; i += REDUCE_GROUP) s += base[i] * base[i];
  scratch[lid] = s;
  tree_sum(scratch, lid, REDUCE_GROUP);
  if (lid == 0) partial[partial_offset + g] = scratch[0];
}

// A training step's control for the optimizer's kernels (kernels/optim.cl), from the partial sums
// of squares of every gradient (sum_squares above, one slice after another) and the loss terms,
// on one work-item in a fixed order:
//   control[0] = the clipping coefficient max_norm / (norm + 1e-6) when below 1, else 1, with norm
//                the root of the sum over partial sums clip_first .. clip_end - 1;
//   control[1] = 1 (the scale of unclipped gradients);
//   control[2] = 1 when any partial sum or loss term is not finite (the update is skipped), else 0.
// The sum runs in double where the device has it, in the order the host sums the same partial
// sums for the step's reported norm (lib/optim/grad_clip.cpp), so both agree bit for bit there.
#if defined(cl_khr_fp64)
#pragma OPENCL EXTENSION cl_khr_fp64 : enable
typedef double control_accumulator;
#else
typedef float control_accumulator;
#endif
kernel void step_control(const int groups, const int clip_first, const int clip_end, const real max_norm,
                         const int terms_count, global const real* partial, const int partial_offset,
                         global const real* terms, const int terms_offset, global real* control,
                         const int control_offset) {
  if (get_global_id(0) != 0) return;
  int finite = 1;
  control_accumulator sum = 0;
  for (int g = 0; g < groups; ++g) {
    const real v = partial[partial_offset + g];
    if (!isfinite(v)) finite = 0;
    if (g >= clip_first && g < clip_end) sum += (control_accumulator)v;
  }
  for (int t = 0; t < terms_count; ++t)
    if (!isfinite(terms[terms_offset + t])) finite = 0;
  real coefficient = 1;
  if (max_norm > (real)0) {
    const control_accumulator c = (control_accumulator)max_norm / (sqrt(sum) + (control_accumulator)1e-6);
    if (c < (control_accumulator)1) coefficient = (real)c;
  }
  control[control_offset] = coefficient;
  control[control_offset + 1] = 1;
  control[control_offset + 2] = finite ? 0 : 1;
}
