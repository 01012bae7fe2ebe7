// Batch normalisation over (N, C, inner) tensors, per channel c (nn.BatchNorm2d with inner = H*W),
// with an optional fused LeakyReLU after it:
//   y = act(gamma[c] * (x - mean[c]) / sqrt(var[c] + eps) + beta[c]).
// In training mean and var are the batch's (var biased), reduced by one work-group of BN_GROUP
// items per channel; the running statistics follow PyTorch's update (momentum, var unbiased). In
// evaluation they are the running ones. The per-channel reductions run in a fixed order (each
// item a fixed stride, then a fixed-shape tree, no atomics), so the same inputs give the same bits.
#ifndef BN_GROUP
#define BN_GROUP 64
#endif

// The tree sum of the group's items' values; every item gets the result.
real group_sum(local real* scratch, const int lid, const real value) {
  scratch[lid] = value;
  tree_sum(scratch, lid, BN_GROUP);
  const real sum = scratch[0];
  barrier(CLK_LOCAL_MEM_FENCE);
  return sum;
}

// mean[c] and var[c] (biased) of the batch, in two passes (the mean, then the squared deviations
// from it, which keeps var exact where mean^2 >> var), and the running statistics' update.
kernel __attribute__((reqd_work_group_size(BN_GROUP, 1, 1))) void batch_norm_statistics(
    const int batch, const int channels, const int inner, global const real* x, const int x_offset,
    global real* mean, const int mean_offset, global real* var, const int var_offset, global real* running_mean,
    const int running_mean_offset, global real* running_var, const int running_var_offset, const real momentum) {
  local real scratch[BN_GROUP];
  const int c = get_group_id(0), lid = get_local_id(0);
  const int count = batch * inner;
  real sum = 0;
  for (int n = 0; n < batch; ++n) {
    global const real* plane = x + x_offset + (n * channels + c) * inner;
    for (int p = lid; p < inner; p += BN_GROUP) sum += plane[p];
  }
  const real m = group_sum(scratch, lid, sum) / (real)count;
  real squares = 0;
  for (int n = 0; n < batch; ++n) {
    global const real* plane = x + x_offset + (n * channels + c) * inner;
    for (int p = lid; p < inner; p += BN_GROUP) {
      const real d = plane[p] - m;
      squares += d * d;
    }
  }
  const real v = group_sum(scratch, lid, squares) / (real)count;
  if (lid != 0) return;
  mean[mean_offset + c] = m;
  var[var_offset + c] = v;
  const real unbiased = count > 1 ? v * (real)count / (real)(count - 1) : v;
  running_mean[running_mean_offset + c] = ((real)1 - momentum) * running_mean[running_mean_offset + c] + momentum * m;
  running_var[running_var_offset + c] = ((real)1 - momentum) * running_var[running_var_offset + c] + momentum * unbiased;
}

// y from the statistics (the batch's or the running ones). Dimension 0 runs along a channel's
// positions, dimension 1 over the (n, c) rows.
kernel void batch_norm_forward(const int rows, const int channels, const int inner, global const real* x,
                               const int x_offset, global const real* mean, const int mean_offset,
                               global const real* var, const int var_offset, global const real* gamma,
                               const int gamma_offset, global const real* beta, const int beta_offset, const real eps,
                               const int leaky, const real slope, global real* y, const int y_offset) {
  const int p = get_global_id(0), row = get_global_id(1);
  if (p >= inner || row >= rows) return;
  const int c = row % channels;
  const real scale = gamma[gamma_offset + c] / sqrt(var[var_offset + c] + eps);
  real value = (x[x_offset + row * inner + p] - mean[mean_offset + c]) * scale + beta[beta_offset + c];
  if (leaky && value < (real)0) value *= slope;
  y[y_offset + row * inner + p] = value;
}

// Per channel: sum_dy[c] = sum dz and sum_dy_xhat[c] = sum dz * xhat, added into the gradients of
// beta and gamma too (dz: the gradient after the activation's backward).
kernel __attribute__((reqd_work_group_size(BN_GROUP, 1, 1))) void batch_norm_backward_reduce(
    const int batch, const int channels, const int inner, global const real* dz, const int dz_offset,
    global const real* x, const int x_offset, global const real* mean, const int mean_offset,
    global const real* var, const int var_offset, const real eps, global real* sums, const int sums_offset,
    global real* dgamma, const int dgamma_offset, global real* dbeta, const int dbeta_offset) {
  local real scratch[BN_GROUP];
  const int c = get_group_id(0), lid = get_local_id(0);
  const real m = mean[mean_offset + c], inverse_std = (real)1 / sqrt(var[var_offset + c] + eps);
  real sum_dz = 0, sum_dz_xhat = 0;
  for (int n = 0; n < batch; ++n) {
    const int plane = (n * channels + c) * inner;
    for (int p = lid; p < inner; p += BN_GROUP) {
      const real g = dz[dz_offset + plane + p];
      sum_dz += g;
      sum_dz_xhat += g * (x[x_offset + plane + p] - m) * inverse_std;
    }
  }
  const real total_dz = group_sum(scratch, lid, sum_dz);
  const real total_dz_xhat = group_sum(scratch, lid, sum_dz_xhat);
  if (lid != 0) return;
  sums[sums_offset + 2 * c] = total_dz;
  sums[sums_offset + 2 * c + 1] = total_dz_xhat;
  dgamma[dgamma_offset + c] += total_dz_xhat;
  dbeta[dbeta_offset + c] += total_dz;
}

// dx = gamma / sqrt(var + eps) * (dz - sum_dz / M - xhat * sum_dz_xhat / M) in training (M = N *
// inner: the statistics depend on x), gamma / sqrt(var + eps) * dz in evaluation.
kernel void batch_norm_backward_input(const int rows, const int channels, const int inner, global const real* dz,
                                      const int dz_offset, global const real* x, const int x_offset,
                                      global const real* mean, const int mean_offset, global const real* var,
                                      const int var_offset, global const real* gamma, const int gamma_offset,
                                      global const real* sums, const int sums_offset, const real eps,
                                      const int training, global real* dx, const int dx_offset) {
  const int p = get_global_id(0), row = get_global_id(1);
  if (p >= inner || row >= rows) return;
  const int c = row % channels, i = row * inner + p;
  const real inverse_std = (real)1 / sqrt(var[var_offset + c] + eps);
  const real scale = gamma[gamma_offset + c] * inverse_std;
  real g = dz[dz_offset + i];
  if (training) {
    const real count = (real)(rows / channels * inner);
    const real xhat = (x[x_offset + i] - mean[mean_offset + c]) * inverse_std;
    g = g - sums[sums_offset + 2 * c] / count - xhat * sums[sums_offset + 2 * c + 1] / count;
  }
  dx[dx_offset + i] = scale * g;
}
