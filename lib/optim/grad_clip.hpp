#pragma once
// Gradient norms and clipping, as torch.nn.utils.clip_grad_norm_ does it: the global L2 norm over a
// set of gradients, and when it exceeds max_norm every gradient is scaled by max_norm / (norm + 1e-6).
// The norm is reduced in a fixed order (kernels/reduce.cl, then the host in double), so the same
// gradients give the same bits.
#include <string>
#include <vector>

#include "layers/parameter.hpp"

namespace magicvo {

// The partial sums of squares of several tensors, enqueued and not yet read: tensor i's are
// partial[first[i] .. first[i + 1] - 1], one per work-group of kernels/reduce.cl's sum_squares.
// One launch covers every tensor on one buffer (a packed model's gradients: all of them); each
// launch's table of tensors (kernels/reduce.cl) stays on the device for the next call.
template <typename T>
struct SquareSums {
  struct Launch {
    size_t begin = 0, end = 0;  // the tensors it covers
    std::vector<int> table;     // as sum_squares reads it
    cl::Buffer table_on_device;
  };
  Tensor<T> partial;
  std::vector<size_t> first;
  std::vector<Launch> launches;
};
// `reuse`: the sums of the previous call on the same tensors, whose buffers this call reuses
// (a training step then allocates and writes nothing).
template <typename T>
SquareSums<T> enqueue_sums_of_squares(const std::vector<const Tensor<T>*>& tensors, const SquareSums<T>* reuse = nullptr);
// From the partial sums read back: each tensor's sum, in double, in group order.
template <typename T>
std::vector<double> tensor_sums(const SquareSums<T>& sums, const std::vector<T>& partial);
// The sum over tensors begin .. end - 1, group after group in one double accumulator: the order of
// the device's step_control (kernels/reduce.cl), so the two agree bit for bit.
template <typename T>
double range_sum(const SquareSums<T>& sums, const std::vector<T>& partial, size_t begin, size_t end);

// sum of squares of one tensor, deterministic.
template <typename T>
double sum_of_squares(const Tensor<T>& tensor);

// The sum of squares of each tensor, with the same bits as sum_of_squares gives each, but one
// blocking read for all of them (a training step measures every gradient: 38 tensors in MagicVO).
template <typename T>
std::vector<double> sums_of_squares(const std::vector<const Tensor<T>*>& tensors);

// sqrt of the sum over `parameters` of their gradients' squares.
template <typename T>
double global_grad_norm(const ParameterList<T>& parameters);

// Clips `parameters`' gradients to global norm `max_norm`; returns the norm before clipping.
template <typename T>
double clip_grad_norm(const ParameterList<T>& parameters, double max_norm);
// The same, with the norm already measured (a training step measures every gradient once).
template <typename T>
void clip_to_norm(const ParameterList<T>& parameters, double norm, double max_norm);

// The parameters whose names start with `prefix` ("lstm." for the paper's clipping of the LSTM).
template <typename T>
ParameterList<T> parameters_with_prefix(const ParameterList<T>& parameters, const std::string& prefix);

}  // namespace magicvo
