// The pointwise part of an LSTM step, PyTorch's conventions: gates i, f, g, o in blocks of H,
//   i = sigmoid, f = sigmoid, g = tanh, o = sigmoid,  c_t = f*c_{t-1} + i*g,  h_t = o*tanh(c_t).
// Buffers of one direction of one layer, all row-major over (batch b, step t):
//   gates (B, T, 4H): the step's pre-activations x·W_ih^T + h_{t-1}·W_hh^T on entry (biases are
//                     added here), the activations i, f, g, o on exit (kept for backward);
//   cell  (B, T, H):  c_t;
//   out   (B, T, out_stride): h_t at column out_column + j (directions side by side).
// t_prev is the step the recurrence comes from (t-1 forward, t+1 reverse), or -1 at the start.

inline real sigmoid(const real x) { return (real)1 / ((real)1 + exp(-x)); }

kernel void lstm_cell_forward(const int hidden, const int steps, const int t, const int t_prev,
                              global real* gates, const int gates_offset, global const real* bias_ih,
                              const int bias_ih_offset, global const real* bias_hh, const int bias_hh_offset,
                              global real* cell, const int cell_offset, global real* out, const int out_offset,
                              const int out_stride, const int out_column) {
  const int j = get_global_id(0);
  const int b = get_global_id(1);
  if (j >= hidden) return;
  global real* g4 = gates + gates_offset + (b * steps + t) * 4 * hidden;
  const real i = sigmoid(g4[j] + bias_ih[bias_ih_offset + j] + bias_hh[bias_hh_offset + j]);
  const real f = sigmoid(g4[hidden + j] + bias_ih[bias_ih_offset + hidden + j] + bias_hh[bias_hh_offset + hidden + j]);
  const real g = tanh(g4[2 * hidden + j] + bias_ih[bias_ih_offset + 2 * hidden + j] +
                      bias_hh[bias_hh_offset + 2 * hidden + j]);
  const real o = sigmoid(g4[3 * hidden + j] + bias_ih[bias_ih_offset + 3 * hidden + j] +
                         bias_hh[bias_hh_offset + 3 * hidden + j]);
  const real c_prev = t_prev >= 0 ? cell[cell_offset + (b * steps + t_prev) * hidden + j] : (real)0;
  const real c = f * c_prev + i * g;
  g4[j] = i;
  g4[hidden + j] = f;
  g4[2 * hidden + j] = g;
  g4[3 * hidden + j] = o;
  cell[cell_offset + (b * steps + t) * hidden + j] = c;
  out[out_offset + (b * steps + t) * out_stride + out_column + j] = o * tanh(c);
}

// One step back through time. dh = dout[t] + dh_rec (the recurrent gradient h_t receives from the
// step processed before this one, or 0 when has_rec is 0); dc_carry holds dc_{t+1}*f_{t+1} on entry
// (ignored when has_rec is 0) and dc_t*f_t on exit. Writes the pre-activation gradients to dgates.
kernel void lstm_cell_backward(const int hidden, const int steps, const int t, const int t_prev,
                               global const real* gates, const int gates_offset, global const real* cell,
                               const int cell_offset, global const real* dout, const int dout_offset,
                               const int out_stride, const int out_column, global const real* dh_rec,
                               const int dh_rec_offset, const int has_rec, global real* dc_carry,
                               const int dc_carry_offset, global real* dgates, const int dgates_offset) {
  const int j = get_global_id(0);
  const int b = get_global_id(1);
  if (j >= hidden) return;
  global const real* g4 = gates + gates_offset + (b * steps + t) * 4 * hidden;
  const real i = g4[j], f = g4[hidden + j], g = g4[2 * hidden + j], o = g4[3 * hidden + j];
  const real c = cell[cell_offset + (b * steps + t) * hidden + j];
  const real c_prev = t_prev >= 0 ? cell[cell_offset + (b * steps + t_prev) * hidden + j] : (real)0;
  const real tanh_c = tanh(c);
  real dh = dout[dout_offset + (b * steps + t) * out_stride + out_column + j];
  real dc = 0;
  if (has_rec) {
    dh += dh_rec[dh_rec_offset + b * hidden + j];
    dc = dc_carry[dc_carry_offset + b * hidden + j];
  }
  dc += dh * o * ((real)1 - tanh_c * tanh_c);
  global real* d4 = dgates + dgates_offset + (b * steps + t) * 4 * hidden;
  d4[j] = dc * g * i * ((real)1 - i);
  d4[hidden + j] = dc * c_prev * f * ((real)1 - f);
  d4[2 * hidden + j] = dc * i * ((real)1 - g * g);
  d4[3 * hidden + j] = dh * tanh_c * o * ((real)1 - o);
  dc_carry[dc_carry_offset + b * hidden + j] = dc * f;
}
