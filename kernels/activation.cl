// Bias and LeakyReLU, shared by convolutions (inner = H*W) and fully connected layers (inner = 1).
// Tensors are (N, C, inner), row-major; each is passed as (buffer, element offset).
// The slope is positive, so sign(output) == sign(pre-activation): the backward pass reads the
// layer's output and no pre-activation copy is kept.

// y = act(y + bias[c]) in place, where act is LeakyReLU(slope) when apply_activation != 0.
// Dimension 0 runs along one channel's positions, 16 per work-item (one vector, or the row's last
// inner % 16 one by one), and dimension 1 over the (n, c) rows, so the channel is found once per
// 16 elements (one element per item, with its division, made this pass compute-bound on CPUs).
kernel void bias_activation_forward(const int rows, const int channels, const int inner, global real* y,
                                    const int y_offset, global const real* bias, const int bias_offset,
                                    const int has_bias, const int apply_activation, const real slope) {
  const int p0 = get_global_id(0) * 16, row = get_global_id(1);
  if (p0 >= inner || row >= rows) return;
  global real* line = y + y_offset + row * inner;
  const real b = has_bias ? bias[bias_offset + row % channels] : (real)0;
  if (p0 + 16 <= inner) {
    real16 value = vload16(0, line + p0);
    if (has_bias) value += b;
    if (apply_activation) value = select(value, value * slope, value < (real16)0);
    vstore16(value, 0, line + p0);
  } else {
    for (int p = p0; p < inner; ++p) {
      real value = line[p];
      if (has_bias) value += b;
      if (apply_activation && value < (real)0) value *= slope;
      line[p] = value;
    }
  }
}

// dz = dy * act'(.) judged from the output y; dz may alias dy.
kernel void leaky_relu_backward(const int total, global const real* dy, const int dy_offset, global const real* y,
                                const int y_offset, global real* dz, const int dz_offset, const real slope) {
  const int i = get_global_id(0);
  if (i >= total) return;
  const real g = dy[dy_offset + i];
  dz[dz_offset + i] = y[y_offset + i] > (real)0 ? g : g * slope;
}

// db[c] += sum over n and the inner positions of dz[n, c, :]. One work-group of BIAS_GRAD_GROUP
// work-items per channel; each sums a fixed stride of the elements, then a fixed-shape tree adds
// the partial sums: the same inputs give the same bits on the same device (no atomics).
#ifndef BIAS_GRAD_GROUP
#define BIAS_GRAD_GROUP 64
#endif
kernel __attribute__((reqd_work_group_size(BIAS_GRAD_GROUP, 1, 1))) void bias_grad(
    const int batch, const int channels, const int inner, global const real* dz, const int dz_offset, global real* db,
    const int db_offset) {
  local real partial[BIAS_GRAD_GROUP];
  const int c = get_group_id(0);
  const int lid = get_local_id(0);
  real sum = 0;
  // Item lid takes the positions p = lid, lid + BIAS_GRAD_GROUP, ... of each n in turn, without a
  // division per element; with one position per channel (fully connected layers) it takes every
  // BIAS_GRAD_GROUP-th row instead.
  if (inner == 1) {
    for (int n = lid; n < batch; n += BIAS_GRAD_GROUP) sum += dz[dz_offset + n * channels + c];
  } else {
    for (int n = 0; n < batch; ++n) {
      global const real* plane = dz + dz_offset + (n * channels + c) * inner;
      for (int p = lid; p < inner; p += BIAS_GRAD_GROUP) sum += plane[p];
    }
  }
  partial[lid] = sum;
  tree_sum(partial, lid, BIAS_GRAD_GROUP);
  if (lid == 0) db[db_offset + c] += partial[0];
}
