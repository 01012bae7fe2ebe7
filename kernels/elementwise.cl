// Element-wise vector operations over `n` elements. Each tensor is (buffer, element offset).

// y = x * scale (in place when x and y are the same)
kernel void scale(const int n, const real factor, global const real* x, const int x_offset, global real* y,
                  const int y_offset) {
  const int i = get_global_id(0);
  if (i >= n) return;
  y[y_offset + i] = factor * x[x_offset + i];
}

// y = value, 16 elements per work-item (launched over ceil(n / 16) items) with one vector store,
// the last n % 16 one by one. A kernel rather than clEnqueueFillBuffer, which PoCL runs on one
// thread; one element per item ran at 9 GB/s, 16 at 26 (`magicvo bench memory`'s device fill, AVX2).
// Zeroing the paper's gradients is 1.2 GB a step.
kernel void fill(const int n, const real value, global real* y, const int y_offset) {
  const int first = get_global_id(0) * 16;
  if (first >= n) return;
  global real* out = y + y_offset + first;
  if (first + 16 <= n) {
    vstore16((real16)(value), 0, out);
    return;
  }
  for (int i = 0; i < n - first; ++i) out[i] = value;
}
