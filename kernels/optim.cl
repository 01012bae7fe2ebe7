// Optimizer updates, 16 parameter elements per work-item (see FOR_EACH_CHUNK), as torch.optim computes them
// (weight decay as L2: g = grad + weight_decay * p).
//
// Each reads the step's control (kernels/reduce.cl's step_control, or the optimizer's own
// {1, 1, 0}): control[scale_index] scales the gradient (the clipping coefficient for a clipped
// parameter, 1 for the others), and control[2] != 0 skips the update altogether (a gradient or the
// loss was not finite), so that no blocking read is needed between backward and the update.
#define CONTROL_ARGS global const real *control, const int control_offset, const int scale_index
#define SKIPPED (control[control_offset + 2] != (real)0)
#define GRAD_SCALE (control[control_offset + scale_index])

// Each work-item updates 16 consecutive elements with vector loads, or the last n % 16 one by one,
// so that PoCL runs the arithmetic 16 wide (one element per item ran scalar, at 5 GB/s). The
// expressions are the same either way, so are the bits. Launched over ceil(n / 16) items.
#define VLOAD(base, at) vload16(0, (base) + (at))
#define VSTORE(value, base, at) vstore16((value), 0, (base) + (at))
#define SLOAD(base, at) (base)[at]
#define SSTORE(value, base, at) ((base)[at] = (value))
#define FOR_EACH_CHUNK(n, UPDATE)                                      \
  const int first = get_global_id(0) * 16;                             \
  if (first >= (n) || SKIPPED) return;                                 \
  const real grad_scale = GRAD_SCALE;                                  \
  if (first + 16 <= (n)) {                                             \
    UPDATE(real16, VLOAD, VSTORE, first)                               \
  } else {                                                             \
    for (int e = first; e < (n); ++e) UPDATE(real, SLOAD, SSTORE, e)   \
  }

// Adagrad: sum += g^2; p -= lr_t * g / (sqrt(sum) + eps), lr_t = lr / (1 + (step - 1) * lr_decay).
#define ADAGRAD_UPDATE(V, LOAD, STORE, i)                                             \
  {                                                                                   \
    const V p = LOAD(param + param_offset, i);                                        \
    const V g = LOAD(grad + grad_offset, i) * grad_scale + weight_decay * p;          \
    const V s = LOAD(sum + sum_offset, i) + g * g;                                    \
    STORE(s, sum + sum_offset, i);                                                    \
    STORE(p - lr_t * g / (sqrt(s) + eps), param + param_offset, i);                   \
  }
kernel void adagrad_step(const int n, global real* param, const int param_offset, global const real* grad,
                         const int grad_offset, global real* sum, const int sum_offset, const real lr_t,
                         const real eps, const real weight_decay, CONTROL_ARGS) {
  FOR_EACH_CHUNK(n, ADAGRAD_UPDATE)
}

// Adam: m = b1 m + (1-b1) g; v = b2 v + (1-b2) g^2;
// p -= (lr / (1 - b1^t)) * m / (sqrt(v) / sqrt(1 - b2^t) + eps).
#define ADAM_UPDATE(V, LOAD, STORE, i)                                                          \
  {                                                                                             \
    const V p = LOAD(param + param_offset, i);                                                  \
    const V g = LOAD(grad + grad_offset, i) * grad_scale + weight_decay * p;                    \
    const V m = beta1 * LOAD(exp_avg + exp_avg_offset, i) + ((real)1 - beta1) * g;              \
    const V v = beta2 * LOAD(exp_avg_sq + exp_avg_sq_offset, i) + ((real)1 - beta2) * g * g;    \
    STORE(m, exp_avg + exp_avg_offset, i);                                                      \
    STORE(v, exp_avg_sq + exp_avg_sq_offset, i);                                                \
    STORE(p - step_size * m / (sqrt(v) / bias_correction2_sqrt + eps), param + param_offset, i); \
  }
kernel void adam_step(const int n, global real* param, const int param_offset, global const real* grad,
                      const int grad_offset, global real* exp_avg, const int exp_avg_offset, global real* exp_avg_sq,
                      const int exp_avg_sq_offset, const real beta1, const real beta2, const real step_size,
                      const real bias_correction2_sqrt, const real eps, const real weight_decay, CONTROL_ARGS) {
  FOR_EACH_CHUNK(n, ADAM_UPDATE)
}

// SGD with momentum (dampening 0, not Nesterov): buf = first ? g : momentum * buf + g; p -= lr * buf.
#define SGD_UPDATE(V, LOAD, STORE, i)                                                 \
  {                                                                                   \
    const V p = LOAD(param + param_offset, i);                                        \
    const V g = LOAD(grad + grad_offset, i) * grad_scale + weight_decay * p;          \
    V direction = g;                                                                  \
    if (momentum != (real)0) {                                                        \
      direction = first_step ? g : momentum * LOAD(buffer + buffer_offset, i) + g;    \
      STORE(direction, buffer + buffer_offset, i);                                    \
    }                                                                                 \
    STORE(p - lr * direction, param + param_offset, i);                               \
  }
kernel void sgd_step(const int n, global real* param, const int param_offset, global const real* grad,
                     const int grad_offset, global real* buffer, const int buffer_offset, const real lr,
                     const real momentum, const real weight_decay, const int first_step, CONTROL_ARGS) {
  FOR_EACH_CHUNK(n, SGD_UPDATE)
}
