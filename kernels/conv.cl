// im2col and col2im for 2-D convolution over a batch of NCHW images, square kernels, any stride and
// padding. For `images` images, col has shape (C*K*K, images*OH*OW): row (c*K + kh)*K + kw, column
// i*OH*OW + oh*OW + ow, holding x[i, c, oh*STRIDE - PAD + kh, ow*STRIDE - PAD + kw] (0 outside the
// image). The convolution of the whole batch is then one GEMM, y' (O, images*OH*OW) = W (O, C*K*K) * col,
// with y' in channel-major order (swap_leading_axes puts it back to (images, O, OH*OW)), and the
// gradient of x is col2im(W^T * dy'). Geometry comes in as -D parameters (KSIZE, STRIDE, PAD), so
// each layer shape has its own build.

kernel void im2col(const int channels, const int height, const int width, const int out_height, const int out_width,
                   const int images, global const real* x, const int x_offset, global real* col, const int col_offset) {
  // 16 output positions of a row per work-item (dimension 0): the divisions below are once per
  // 16 elements (per element, PoCL ran this pass compute-bound), and the positions that fall in
  // the padding are found as two ranges, so the copy loop tests nothing per element.
  const int ow0 = get_global_id(0) * 16, oh = get_global_id(1);
  const int rows = channels * KSIZE * KSIZE;
  int row, kw, kh;  // row = (c*K + kh)*K + kw
  const int image = divide(get_global_id(2), rows, &row);
  if (ow0 >= out_width || oh >= out_height || image >= images) return;
  const int c = divide(divide(row, KSIZE, &kw), KSIZE, &kh);
  const int h = oh * STRIDE - PAD + kh;
  const int out_area = out_height * out_width;
  global real* out = col + col_offset + (row * images + image) * out_area + oh * out_width;
  const int ow_end = min(out_width, ow0 + 16);
  // w = ow*STRIDE - PAD + kw lies in [0, width) for ow in [lo, hi).
  const int lo_numerator = PAD - kw, hi_numerator = width - 1 + PAD - kw;
  int lo = lo_numerator > 0 ? (lo_numerator + STRIDE - 1) / STRIDE : 0;
  int hi = hi_numerator < 0 ? 0 : hi_numerator / STRIDE + 1;
  if (h < 0 || h >= height) lo = hi = ow_end;
  lo = clamp(lo, ow0, ow_end);
  hi = clamp(hi, lo, ow_end);
  global const real* line = x + x_offset + ((image * channels + c) * height + clamp(h, 0, height - 1)) * width - PAD + kw;
#if STRIDE <= 2
  // The common case, 16 outputs all inside the image, as vector loads and one vector store (the
  // element loop below runs scalar on PoCL). Stride 2 takes the even elements of the 31 it needs,
  // from two loads that end at the last of them (a load past it could leave the buffer).
  if (lo == ow0 && hi == ow0 + 16) {
#if STRIDE == 1
    vstore16(vload16(0, line + ow0), 0, out + ow0);
#else
    const real16 first = vload16(0, line + 2 * ow0), second = vload16(0, line + 2 * ow0 + 15);
    vstore16((real16)(first.even, second.odd), 0, out + ow0);
#endif
    return;
  }
#endif
  for (int ow = ow0; ow < lo; ++ow) out[ow] = (real)0;
  for (int ow = lo; ow < hi; ++ow) out[ow] = line[ow * STRIDE];
  for (int ow = hi; ow < ow_end; ++ow) out[ow] = (real)0;
}

// dx[i, c, h, w] = sum of dcol over every (kh, kw, oh, ow) that im2col read x[i, c, h, w] into,
// gathered in a fixed order (kh, then kw): no atomics, deterministic. Dimension 0 runs over the w
// of one phase (w = q*STRIDE + phase; the phase is part of dimension 2), 16 of them per
// work-item: then which kh and kw reach an element is the same for all 16, and their reads of
// dcol are contiguous (one element per item, with its divisions, ran compute-bound on PoCL).
kernel void col2im(const int channels, const int height, const int width, const int out_height, const int out_width,
                   const int images, global const real* col, const int col_offset, global real* dx,
                   const int dx_offset) {
  const int q0 = get_global_id(0) * 16;
  const int h = get_global_id(1);
  int phase, c;
  const int plane = divide(get_global_id(2), STRIDE, &phase);
  const int image = divide(plane, channels, &c);
  const int phase_width = (width - phase + STRIDE - 1) / STRIDE;  // the w of this phase
  if (q0 >= phase_width || h >= height || image >= images) return;
  const int count = min(16, phase_width - q0);
  const int out_area = out_height * out_width;
  const int row_stride = images * out_area;
  global const real* dcol = col + col_offset + image * out_area;
  // The 16 sums as one vector: a run of dcol that lies wholly inside its row is one vector load,
  // else its elements one by one, 0 where they fall outside (either way every sum adds the same
  // terms in the same order, so the bits are those of the element loop).
  real16 sum = (real16)(0);
  for (int kh = 0; kh < KSIZE; ++kh) {
    const int h_numerator = h + PAD - kh;
    int h_rest;
    const int oh = divide(h_numerator, STRIDE, &h_rest);
    if (h_numerator < 0 || h_rest != 0 || oh >= out_height) continue;
#pragma unroll
    for (int kw = 0; kw < KSIZE; ++kw) {
      const int w_numerator = phase + PAD - kw;  // + q*STRIDE: divisible by STRIDE or not for every q alike
      int w_rest;
      const int w_quotient = divide(w_numerator, STRIDE, &w_rest);
      if (w_rest != 0) continue;
      global const real* line = dcol + ((c * KSIZE + kh) * KSIZE + kw) * row_stride + oh * out_width;
      const int first = q0 + w_quotient;
      if (count == 16 && first >= 0 && first + 16 <= out_width) {
        sum += vload16(0, line + first);
        continue;
      }
      real values[16];
#pragma unroll
      for (int j = 0; j < 16; ++j) {
        const int ow = first + j;
        const bool hit = j < count && ow >= 0 && ow < out_width;
        const real value = line[hit ? ow : 0];
        values[j] = hit ? value : (real)0;
      }
      sum += vload16(0, values);
    }
  }
  global real* out = dx + dx_offset + ((image * channels + c) * height + h) * width + phase;
#if STRIDE == 1
  if (count == 16) {
    vstore16(sum, 0, out + q0);
    return;
  }
#endif
  real sums[16];
  vstore16(sum, 0, sums);
  for (int j = 0; j < count; ++j) out[(q0 + j) * STRIDE] = sums[j];
}

// dst (inner, outer, area) = src (outer, inner, area) with its two leading axes swapped. Between
// the batch layout (images, channels, area) and the GEMM's channel-major one (channels, images*area)
// in either direction: outer = images, inner = channels one way, the reverse the other.
// 16 elements of the area per work-item (launched over ceil(area / 16)), one vector copy.
kernel void swap_leading_axes(const int outer, const int inner, const int area, global const real* src,
                              const int src_offset, global real* dst, const int dst_offset) {
  const int p0 = get_global_id(0) * 16, j = get_global_id(1), i = get_global_id(2);
  if (p0 >= area || j >= inner || i >= outer) return;
  global const real* from = src + src_offset + (i * inner + j) * area + p0;
  global real* to = dst + dst_offset + (j * outer + i) * area + p0;
  if (p0 + 16 <= area) {
    vstore16(vload16(0, from), 0, to);
    return;
  }
  for (int p = 0; p < area - p0; ++p) to[p] = from[p];
}

// Direct convolution, for layers with few output channels (conv1 and conv2 of a narrow encoder),
// where im2col's column matrix is many times the size of the images and the GEMM pads its few
// rows to whole tiles: both passes are then bound by memory, not arithmetic. Each work-item takes
// a block of VEC output channels as one vector (explicit: PoCL does not vectorise across items
// through these loops), so every input value is one scalar for the whole vector, and the weights,
// transposed to (C*K*K, O), are read VEC at a time. VEC (1, 2, 4, 8 or 16) divides O. Sums run over
// (c, kh, kw) in that order: deterministic.
#ifndef OUT_TILE
#define OUT_TILE 8  // outputs of a row per item
#endif
#ifndef VEC
#define VEC 1
#endif
#if VEC == 1
typedef real realv;
#define LOADV(i, p) ((p)[i])
#define STOREV(v, i, p) ((p)[i] = (v))
#else
typedef MAGICVO_VECTOR(REAL, VEC) realv;
#define LOADV(i, p) MAGICVO_VECTOR(vload, VEC)(i, p)
#define STOREV(v, i, p) MAGICVO_VECTOR(vstore, VEC)(v, i, p)
#endif

// y[image, o, oh, ow] = sum over (c, kh, kw) of W[o, c, kh, kw] * x[image, c, oh*STRIDE + kh, ow*STRIDE + kw],
// before bias and activation, from x padded by pad_images (so no load needs a bounds check: the
// padding is in the data). Dimension 0: channel blocks; 1: tiles of a row; 2: (image, oh).
kernel void conv_direct_forward(const int channels, const int padded_height, const int padded_width, const int out_channels,
                                const int out_height, const int out_width, const int images,
                                global const real* x, const int x_offset, global const real* weight_t,
                                const int weight_t_offset, global real* y, const int y_offset) {
  const int block = get_global_id(0);
  const int ow0 = get_global_id(1) * OUT_TILE;
  int oh;
  const int image = divide(get_global_id(2), out_height, &oh);
  if (block * VEC >= out_channels || ow0 >= out_width || image >= images) return;
  realv sum[OUT_TILE];
#pragma unroll
  for (int j = 0; j < OUT_TILE; ++j) sum[j] = 0;
  const int blocks = out_channels / VEC;
  for (int c = 0; c < channels; ++c) {
    global const real* plane = x + x_offset + (image * channels + c) * padded_height * padded_width + ow0 * STRIDE;
    for (int kh = 0; kh < KSIZE; ++kh) {
      global const real* line = plane + (oh * STRIDE + kh) * padded_width;
      global const real* w_row = weight_t + weight_t_offset + (c * KSIZE + kh) * KSIZE * out_channels;
#pragma unroll
      for (int kw = 0; kw < KSIZE; ++kw) {
        const realv weight = LOADV(kw * blocks + block, w_row);
#pragma unroll
        for (int j = 0; j < OUT_TILE; ++j) sum[j] += weight * line[j * STRIDE + kw];
      }
    }
  }
  const int area = out_height * out_width;
  global real* out = y + y_offset + (image * out_channels + block * VEC) * area + oh * out_width;
  for (int j = 0; j < OUT_TILE; ++j) {
    const real* lanes = (const real*)&sum[j];
    if (ow0 + j < out_width)
      for (int lane = 0; lane < VEC; ++lane) out[lane * area + ow0 + j] = lanes[lane];
  }
}

// dst (planes, padded_height, padded_width) = src (planes, height, width) placed at (top, left),
// zeros around it: the padding the direct kernels read instead of checking bounds.
kernel void pad_images(const int planes, const int height, const int width, const int top, const int left,
                       const int padded_height, const int padded_width, global const real* src, const int src_offset,
                       global real* dst, const int dst_offset) {
  // 16 positions of a row per work-item: one item per element ran at PoCL's cost per item.
  const int w0 = get_global_id(0) * 16, h = get_global_id(1), plane = get_global_id(2);
  if (w0 >= padded_width || h >= padded_height || plane >= planes) return;
  const int sh = h - top;
  global real* out = dst + dst_offset + (plane * padded_height + h) * padded_width;
  global const real* in = src + src_offset + (plane * height + clamp(sh, 0, height - 1)) * width - left;
  const int w_end = min(padded_width, w0 + 16);
  // The chunk's positions over the source row [left, left + width) copy it, the others are zero:
  // three plain loops, no test per element.
  const bool row_inside = sh >= 0 && sh < height;
  const int copy_begin = row_inside ? clamp(left, w0, w_end) : w_end;
  const int copy_end = row_inside ? clamp(left + width, copy_begin, w_end) : w_end;
  for (int w = w0; w < copy_begin; ++w) out[w] = (real)0;
  for (int w = copy_begin; w < copy_end; ++w) out[w] = in[w];
  for (int w = copy_end; w < w_end; ++w) out[w] = (real)0;
}

// The weight gradient of one image, for the layers above: partial[image, (c*K + kh)*K + kw, o] =
// sum over (oh, ow) of dz[image, oh, ow, o] * x[image, c, oh*STRIDE + kh, ow*STRIDE + kw], with x
// padded by pad_images and dz channel-last (transpose_planes), read VEC channels at a time. Each item holds the KSIZE
// sums of one (channel block, c, kh); conv_direct_weight_grad_sum adds the images in order.
kernel void conv_direct_weight_grad(const int channels, const int padded_height, const int padded_width, const int out_channels,
                                    const int out_height, const int out_width, global const real* x,
                                    const int x_offset, global const real* dz_t, const int dz_t_offset,
                                    global real* partial, const int partial_offset) {
  const int block = get_global_id(0);
  int kh;
  const int c = divide(get_global_id(1), KSIZE, &kh);
  const int image = get_global_id(2);
  if (block * VEC >= out_channels || c >= channels) return;
  const int blocks = out_channels / VEC;
  realv sum[KSIZE];
#pragma unroll
  for (int kw = 0; kw < KSIZE; ++kw) sum[kw] = 0;
  global const real* plane = x + x_offset + (image * channels + c) * padded_height * padded_width;
  for (int oh = 0; oh < out_height; ++oh) {
    global const real* line = plane + (oh * STRIDE + kh) * padded_width;
    global const real* dz_row = dz_t + dz_t_offset + (image * out_height + oh) * out_width * out_channels;
    for (int ow = 0; ow < out_width; ++ow) {
      const realv g = LOADV(ow * blocks + block, dz_row);
#pragma unroll
      for (int kw = 0; kw < KSIZE; ++kw) sum[kw] += g * line[ow * STRIDE + kw];
    }
  }
  global real* out = partial + partial_offset + ((image * channels + c) * KSIZE + kh) * KSIZE * out_channels;
#pragma unroll
  for (int kw = 0; kw < KSIZE; ++kw) STOREV(sum[kw], kw * blocks + block, out);
}

// The input gradient of the layers above, a transposed convolution: dx[image, c, h, w] = sum over
// (o, kh, kw) of W[o, c, kh, kw] * dz[image, o, oh, ow] where h = oh*STRIDE - PAD + kh and
// w = ow*STRIDE - PAD + kw. Each item takes VEC input channels as one vector and OUT_TILE
// positions w = q*STRIDE + phase of one row and one phase, so which kw reach them, and which kh,
// is the same for the whole item (as in col2im). dz comes padded by `dz_left` zeros on the left and
// enough on the right (pad_images), the weights as (O, K, K, C). Sums over (o, kh, kw) in order.
kernel void conv_direct_input_grad(const int channels, const int height, const int width, const int out_channels,
                                   const int out_height, const int dz_width, const int dz_left, const int images,
                                   global const real* dz, const int dz_offset, global const real* weight_x,
                                   const int weight_x_offset, global real* dx, const int dx_offset) {
  const int block = get_global_id(0);
  const int q0 = get_global_id(1) * OUT_TILE;
  int phase, h;
  const int row = divide(get_global_id(2), STRIDE, &phase);
  const int image = divide(row, height, &h);
  if (block * VEC >= channels || image >= images || q0 * STRIDE + phase >= width) return;
  const int blocks = channels / VEC;
  realv sum[OUT_TILE];
#pragma unroll
  for (int j = 0; j < OUT_TILE; ++j) sum[j] = 0;
  for (int o = 0; o < out_channels; ++o) {
    global const real* plane = dz + dz_offset + (image * out_channels + o) * out_height * dz_width + dz_left + q0;
    for (int kh = 0; kh < KSIZE; ++kh) {
      const int h_numerator = h + PAD - kh;
      int h_rest;
      const int oh = divide(h_numerator, STRIDE, &h_rest);
      if (h_numerator < 0 || h_rest != 0 || oh >= out_height) continue;
      global const real* line = plane + oh * dz_width;
      global const real* w_row = weight_x + weight_x_offset + (o * KSIZE + kh) * KSIZE * channels;
#pragma unroll
      for (int kw = 0; kw < KSIZE; ++kw) {
        const int w_numerator = phase + PAD - kw;  // exact division when it is a multiple of STRIDE
        int w_rest;
        const int w_quotient = divide(w_numerator, STRIDE, &w_rest);
        if (w_rest != 0) continue;
        const realv weight = LOADV(kw * blocks + block, w_row);
        global const real* at = line + w_quotient;
#pragma unroll
        for (int j = 0; j < OUT_TILE; ++j) sum[j] += weight * at[j];
      }
    }
  }
  const int area = height * width;
  global real* out = dx + dx_offset + (image * channels + block * VEC) * area + h * width + phase;
  for (int j = 0; j < OUT_TILE; ++j) {
    const real* lanes = (const real*)&sum[j];
    if ((q0 + j) * STRIDE + phase < width)
      for (int lane = 0; lane < VEC; ++lane) out[lane * area + (q0 + j) * STRIDE] = lanes[lane];
  }
}

// grad[o, r] += sum over images, in order, of partial[image, r, o].
kernel void conv_direct_weight_grad_sum(const int rows, const int out_channels, const int images,
                                        global const real* partial, const int partial_offset, global real* grad,
                                        const int grad_offset) {
  const int r = get_global_id(0), o = get_global_id(1);
  if (r >= rows || o >= out_channels) return;
  real sum = 0;
  for (int image = 0; image < images; ++image) sum += partial[partial_offset + (image * rows + r) * out_channels + o];
  grad[grad_offset + o * rows + r] += sum;
}

// dst (planes, cols, rows) = src (planes, rows, cols): each plane transposed.
kernel void transpose_planes(const int planes, const int rows, const int cols, global const real* src,
                             const int src_offset, global real* dst, const int dst_offset) {
  const int j = get_global_id(0), i = get_global_id(1), p = get_global_id(2);
  if (j >= cols || i >= rows || p >= planes) return;
  dst[dst_offset + (p * cols + j) * rows + i] = src[src_offset + (p * rows + i) * cols + j];
}
