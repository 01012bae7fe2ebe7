// Optimizer updates, one work-item per parameter element, as torch.optim computes them
// (weight decay as L2: g = grad + weight_decay * p).
//
// Each reads the step's control (kernels/reduce.cl's step_control, or the optimizer's own
// {1, 1, 0}): control[scale_index] scales the gradient (the clipping coefficient for a clipped
// parameter, 1 for the others), and control[2] != 0 skips the update altogether (a gradient or the
// loss was not finite), so that no blocking read is needed between backward and the update.
#define CONTROL_ARGS global const real *control, const int control_offset, const int scale_index
#define SKIPPED (control[control_offset + 2] != (real)0)
#define GRAD_SCALE (control[control_offset + scale_index])

// Adagrad: sum += g^2; p -= lr_t * g / (sqrt(sum) + eps), lr_t = lr / (1 + (step - 1) * lr_decay).
kernel void adagrad_step(const int n, global real* param, const int param_offset, global const real* grad,
                         const int grad_offset, global real* sum, const int sum_offset, const real lr_t,
                         const real eps, const real weight_decay, CONTROL_ARGS) {
  const int i = get_global_id(0);
  if (i >= n || SKIPPED) return;
  const real p = param[param_offset + i];
  const real g = grad[grad_offset + i] * GRAD_SCALE + weight_decay * p;
  const real s = sum[sum_offset + i] + g * g;
  sum[sum_offset + i] = s;
  param[param_offset + i] = p - lr_t * g / (sqrt(s) + eps);
}

// Adam: m = b1 m + (1-b1) g; v = b2 v + (1-b2) g^2;
// p -= (lr / (1 - b1^t)) * m / (sqrt(v) / sqrt(1 - b2^t) + eps).
kernel void adam_step(const int n, global real* param, const int param_offset, global const real* grad,
                      const int grad_offset, global real* exp_avg, const int exp_avg_offset, global real* exp_avg_sq,
                      const int exp_avg_sq_offset, const real beta1, const real beta2, const real step_size,
                      const real bias_correction2_sqrt, const real eps, const real weight_decay, CONTROL_ARGS) {
  const int i = get_global_id(0);
  if (i >= n || SKIPPED) return;
  const real p = param[param_offset + i];
  const real g = grad[grad_offset + i] * GRAD_SCALE + weight_decay * p;
  const real m = beta1 * exp_avg[exp_avg_offset + i] + ((real)1 - beta1) * g;
  const real v = beta2 * exp_avg_sq[exp_avg_sq_offset + i] + ((real)1 - beta2) * g * g;
  exp_avg[exp_avg_offset + i] = m;
  exp_avg_sq[exp_avg_sq_offset + i] = v;
  param[param_offset + i] = p - step_size * m / (sqrt(v) / bias_correction2_sqrt + eps);
}

// SGD with momentum (dampening 0, not Nesterov): buf = first ? g : momentum * buf + g; p -= lr * buf.
kernel void sgd_step(const int n, global real* param, const int param_offset, global const real* grad,
                     const int grad_offset, global real* buffer, const int buffer_offset, const real lr,
                     const real momentum, const real weight_decay, const int first, CONTROL_ARGS) {
  const int i = get_global_id(0);
  if (i >= n || SKIPPED) return;
  const real p = param[param_offset + i];
  const real g = grad[grad_offset + i] * GRAD_SCALE + weight_decay * p;
  real direction = g;
  if (momentum != (real)0) {
    direction = first ? g : momentum * buffer[buffer_offset + i] + g;
    buffer[buffer_offset + i] = direction;
  }
  param[param_offset + i] = p - lr * direction;
}
