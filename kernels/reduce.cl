// Deterministic reductions: each work-group of REDUCE_GROUP work-items sums a fixed set of elements
// (item l of group g takes elements g*REDUCE_GROUP + l, then every group_count*REDUCE_GROUP after)
// and adds its items' sums in a fixed-shape tree; the host adds the per-group partial sums in order.
#ifndef REDUCE_GROUP
#define REDUCE_GROUP 256
#endif

kernel __attribute__((reqd_work_group_size(REDUCE_GROUP, 1, 1))) void sum_squares(
    const int n, global const real* x, const int x_offset, global real* partial, const int partial_offset) {
  local real scratch[REDUCE_GROUP];
  const int lid = get_local_id(0);
  const int stride = get_num_groups(0) * REDUCE_GROUP;
  real sum = 0;
  for (int i = get_group_id(0) * REDUCE_GROUP + lid; i < n; i += stride) {
    const real v = x[x_offset + i];
    sum += v * v;
  }
  scratch[lid] = sum;
  barrier(CLK_LOCAL_MEM_FENCE);
  for (int width = REDUCE_GROUP / 2; width > 0; width /= 2) {
    if (lid < width) scratch[lid] += scratch[lid + width];
    barrier(CLK_LOCAL_MEM_FENCE);
  }
  if (lid == 0) partial[partial_offset + get_group_id(0)] = scratch[0];
}
