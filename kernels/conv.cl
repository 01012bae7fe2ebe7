// im2col and col2im for 2-D convolution over a batch of NCHW images, square kernels, any stride and
// padding. For `images` images, col has shape (C*K*K, images*OH*OW): row (c*K + kh)*K + kw, column
// i*OH*OW + oh*OW + ow, holding x[i, c, oh*STRIDE - PAD + kh, ow*STRIDE - PAD + kw] (0 outside the
// image). The convolution of the whole batch is then one GEMM, y' (O, images*OH*OW) = W (O, C*K*K) * col,
// with y' in channel-major order (swap_leading_axes puts it back to (images, O, OH*OW)), and the
// gradient of x is col2im(W^T * dy'). Geometry comes in as -D parameters (KSIZE, STRIDE, PAD), so
// each layer shape has its own build.

kernel void im2col(const int channels, const int height, const int width, const int out_height, const int out_width,
                   const int images, global const real* x, const int x_offset, global real* col, const int col_offset) {
  const int column = get_global_id(0);  // oh*OW + ow
  const int row = get_global_id(1);     // (c*K + kh)*K + kw
  const int image = get_global_id(2);
  const int out_area = out_height * out_width;
  if (column >= out_area || row >= channels * KSIZE * KSIZE || image >= images) return;
  const int kw = row % KSIZE;
  const int kh = (row / KSIZE) % KSIZE;
  const int c = row / (KSIZE * KSIZE);
  const int oh = column / out_width, ow = column - (column / out_width) * out_width;
  const int h = oh * STRIDE - PAD + kh, w = ow * STRIDE - PAD + kw;
  real value = 0;
  if (h >= 0 && h < height && w >= 0 && w < width)
    value = x[x_offset + ((image * channels + c) * height + h) * width + w];
  col[col_offset + row * images * out_area + image * out_area + column] = value;
}

// dx[i, c, h, w] = sum of dcol over every (kh, kw, oh, ow) that im2col read x[i, c, h, w] into,
// gathered in a fixed order: one work-item per input element, no atomics, deterministic.
kernel void col2im(const int channels, const int height, const int width, const int out_height, const int out_width,
                   const int images, global const real* col, const int col_offset, global real* dx,
                   const int dx_offset) {
  const int w = get_global_id(0);
  const int h = get_global_id(1);
  const int c = get_global_id(2) % channels, image = get_global_id(2) / channels;
  if (w >= width || h >= height || image >= images) return;
  const int out_area = out_height * out_width;
  const int row_stride = images * out_area;
  real sum = 0;
  for (int kh = 0; kh < KSIZE; ++kh) {
    const int h_numerator = h + PAD - kh;
    if (h_numerator < 0 || h_numerator % STRIDE != 0) continue;
    const int oh = h_numerator / STRIDE;
    if (oh >= out_height) continue;
    for (int kw = 0; kw < KSIZE; ++kw) {
      const int w_numerator = w + PAD - kw;
      if (w_numerator < 0 || w_numerator % STRIDE != 0) continue;
      const int ow = w_numerator / STRIDE;
      if (ow >= out_width) continue;
      sum += col[col_offset + ((c * KSIZE + kh) * KSIZE + kw) * row_stride + image * out_area + oh * out_width + ow];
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
