// im2col and col2im for 2-D convolution over a batch of NCHW images, square kernels, any stride and
// padding. For `images` images, col has shape (C*K*K, images*OH*OW): row (c*K + kh)*K + kw, column
// i*OH*OW + oh*OW + ow, holding x[i, c, oh*STRIDE - PAD + kh, ow*STRIDE - PAD + kw] (0 outside the
// image). The convolution of the whole batch is then one GEMM, y' (O, images*OH*OW) = W (O, C*K*K) * col,
// with y' in channel-major order (swap_leading_axes puts it back to (images, O, OH*OW)), and the
// gradient of x is col2im(W^T * dy'). Geometry comes in as -D parameters (KSIZE, STRIDE, PAD), so
// each layer shape has its own build.

kernel void im2col(const int channels, const int height, const int width, const int out_height, const int out_width,
                   const int images, global const real* x, const int x_offset, global real* col, const int col_offset) {
  // One work-item per col element, dimension 0 along a row of output positions: the divisions
  // below are per (row, image), the same for a whole vector of items (a vector division per
  // element made this pass compute-bound on CPU devices).
  const int ow = get_global_id(0), oh = get_global_id(1);
  const int rows = channels * KSIZE * KSIZE;
  const int row = get_global_id(2) % rows;  // (c*K + kh)*K + kw
  const int image = get_global_id(2) / rows;
  if (ow >= out_width || oh >= out_height || image >= images) return;
  const int kw = row % KSIZE;
  const int kh = (row / KSIZE) % KSIZE;
  const int c = row / (KSIZE * KSIZE);
  const int h = oh * STRIDE - PAD + kh, w = ow * STRIDE - PAD + kw;
  real value = 0;
  if (h >= 0 && h < height && w >= 0 && w < width)
    value = x[x_offset + ((image * channels + c) * height + h) * width + w];
  const int out_area = out_height * out_width;
  col[col_offset + (row * images + image) * out_area + oh * out_width + ow] = value;
}

// dx[i, c, h, w] = sum of dcol over every (kh, kw, oh, ow) that im2col read x[i, c, h, w] into,
// gathered in a fixed order (kh, then kw): one work-item per input element, no atomics,
// deterministic. Dimension 0 runs over the w of one phase (w = q*STRIDE + phase; the phase is
// part of dimension 2): then which kh and kw reach an element is the same for a whole vector of
// items, and their reads of dcol are contiguous (branching per element, and gathering, kept
// CPU devices from vectorising this pass).
kernel void col2im(const int channels, const int height, const int width, const int out_height, const int out_width,
                   const int images, global const real* col, const int col_offset, global real* dx,
                   const int dx_offset) {
  const int q = get_global_id(0);
  const int h = get_global_id(1);
  const int phase = get_global_id(2) % STRIDE, plane = get_global_id(2) / STRIDE;
  const int c = plane % channels, image = plane / channels;
  const int w = q * STRIDE + phase;
  if (w >= width || h >= height || image >= images) return;
  const int out_area = out_height * out_width;
  const int row_stride = images * out_area;
  global const real* dcol = col + col_offset + image * out_area;
  real sum = 0;
  for (int kh = 0; kh < KSIZE; ++kh) {
    const int h_numerator = h + PAD - kh;
    if (h_numerator < 0 || h_numerator % STRIDE != 0 || h_numerator / STRIDE >= out_height) continue;
    const int oh = h_numerator / STRIDE;
#pragma unroll
    for (int kw = 0; kw < KSIZE; ++kw) {
      const int w_numerator = phase + PAD - kw;  // + q*STRIDE: divisible by STRIDE or not for every q alike
      if (w_numerator % STRIDE != 0) continue;
      const int ow = q + w_numerator / STRIDE;
      const bool hit = ow >= 0 && ow < out_width;
      const real value = dcol[((c * KSIZE + kh) * KSIZE + kw) * row_stride + oh * out_width + (hit ? ow : 0)];
      sum += hit ? value : (real)0;
    }
  }
  dx[dx_offset + ((image * channels + c) * height + h) * width + w] = sum;
}

// dst (inner, outer, area) = src (outer, inner, area) with its two leading axes swapped. Between
// the batch layout (images, channels, area) and the GEMM's channel-major one (channels, images*area)
// in either direction: outer = images, inner = channels one way, the reverse the other.
kernel void swap_leading_axes(const int outer, const int inner, const int area, global const real* src,
                              const int src_offset, global real* dst, const int dst_offset) {
  const int p = get_global_id(0), j = get_global_id(1), i = get_global_id(2);
  if (p >= area || j >= inner || i >= outer) return;
  dst[dst_offset + (j * outer + i) * area + p] = src[src_offset + (i * inner + j) * area + p];
}
