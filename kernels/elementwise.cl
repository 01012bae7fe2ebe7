// Element-wise vector operations over `n` elements. Each tensor is (buffer, element offset).

// y = x * scale (in place when x and y are the same)
kernel void scale(const int n, const real factor, global const real* x, const int x_offset, global real* y,
                  const int y_offset) {
  const int i = get_global_id(0);
  if (i >= n) return;
  y[y_offset + i] = factor * x[x_offset + i];
}

// y = value. A kernel rather than clEnqueueFillBuffer, which PoCL runs on one thread (6.7 GB/s
// against 20 for this kernel in `magicvo bench memory`; zeroing the paper's gradients is 1.2 GB).
kernel void fill(const int n, const real value, global real* y, const int y_offset) {
  const int i = get_global_id(0);
  if (i >= n) return;
  y[y_offset + i] = value;
}
