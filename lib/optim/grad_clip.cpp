#include "optim/grad_clip.hpp"

#include <algorithm>
#include <cmath>

#include "core/error.hpp"
#include "runtime/elementwise.hpp"
#include "runtime/launch.hpp"

namespace magicvo {

namespace {
constexpr size_t kReduceGroup = 256;  // REDUCE_GROUP of kernels/reduce.cl, where the device allows it
constexpr size_t kMaxGroups = 256;    // fixed per size, so the summation order depends only on n (and the device)
constexpr size_t kVector = 16;        // elements per load in sum_squares
}  // namespace

namespace {

// The launches of enqueue_sums_of_squares: runs of consecutive tensors on one buffer, each with
// its table (kernels/reduce.cl's sum_squares: the tensors' first groups, then their offsets and sizes).
template <typename T>
std::vector<typename SquareSums<T>::Launch> plan_launches(const std::vector<const Tensor<T>*>& tensors,
                                                          const std::vector<size_t>& first) {
  std::vector<typename SquareSums<T>::Launch> launches;
  for (size_t i = 0; i < tensors.size(); ++i) {
    if (first[i + 1] == first[i]) continue;  // empty
    if (launches.empty() || tensors[i]->buffer()() != tensors[launches.back().end - 1]->buffer()())
      launches.push_back({i, i, {}, {}});
    launches.back().end = i + 1;
  }
  for (auto& l : launches) {
    const size_t count = l.end - l.begin;
    l.table.assign(1 + 3 * count, 0);
    for (size_t k = 0; k < count; ++k) {
      const Tensor<T>& t = *tensors[l.begin + k];
      l.table[k] = as_int(first[l.begin + k]);
      l.table[1 + count + 2 * k] = as_int(t.offset());
      l.table[2 + count + 2 * k] = as_int(t.numel());
    }
    l.table[count] = as_int(first[l.end]);
  }
  return launches;
}

}  // namespace

template <typename T>
SquareSums<T> enqueue_sums_of_squares(const std::vector<const Tensor<T>*>& tensors, const SquareSums<T>* reuse) {
  SquareSums<T> sums;
  sums.first.assign(tensors.size() + 1, 0);
  if (tensors.empty()) return sums;
  Context& context = tensors.front()->context();
  const size_t group = context.reduction_group(kReduceGroup);
  // Tensor i's groups sum equal blocks of it alone, whichever launch covers it: the groups, the
  // order and so the bits depend only on the tensor's size.
  for (size_t i = 0; i < tensors.size(); ++i)
    sums.first[i + 1] = sums.first[i] + (tensors[i]->numel() == 0 ? 0 : std::min(kMaxGroups, (tensors[i]->numel() + kVector * group - 1) / (kVector * group)));
  if (sums.first.back() == 0) return sums;
  sums.launches = plan_launches(tensors, sums.first);
  const bool same = reuse && reuse->first == sums.first && reuse->launches.size() == sums.launches.size() &&
                    std::equal(sums.launches.begin(), sums.launches.end(), reuse->launches.begin(),
                               [](const auto& a, const auto& b) { return a.table == b.table; });
  if (same) {
    sums.partial = reuse->partial;
    for (size_t l = 0; l < sums.launches.size(); ++l) sums.launches[l].table_on_device = reuse->launches[l].table_on_device;
  } else {
    sums.partial = Tensor<T>(context, {sums.first.back()});
    for (auto& l : sums.launches) {
      // A host write of the whole table, not CL_MEM_COPY_HOST_PTR: Oclgrind's uninitialised-value
      // check sees only host writes (Context::new_buffer).
      const size_t bytes = l.table.size() * sizeof(int);
      l.table_on_device = context.new_buffer(bytes, "the gradient norm's table of tensors");
      context.queue().enqueueWriteBuffer(l.table_on_device, CL_TRUE, 0, bytes, l.table.data());
    }
  }
  cl::Kernel& kernel =
      context.kernel("reduce", "sum_squares", precision_options<T>() + " -DREDUCE_GROUP=" + std::to_string(group) +
                         context.item_walk_option());
  for (const auto& l : sums.launches) {
    const size_t groups = sums.first[l.end] - sums.first[l.begin];
    launch_in_groups(context, kernel, cl::NDRange(groups * group), cl::NDRange(group), as_int(l.end - l.begin),
                     as_int(sums.first[l.begin]), l.table_on_device, tensors[l.begin]->buffer(), sums.partial);
  }
  return sums;
}

template <typename T>
std::vector<double> tensor_sums(const SquareSums<T>& sums, const std::vector<T>& partial) {
  std::vector<double> out(sums.first.size() - 1, 0.0);
  for (size_t i = 0; i + 1 < sums.first.size(); ++i)
    for (size_t g = sums.first[i]; g < sums.first[i + 1]; ++g) out[i] += double(partial[g]);
  return out;
}

template <typename T>
double range_sum(const SquareSums<T>& sums, const std::vector<T>& partial, size_t begin, size_t end) {
  double sum = 0;
  for (size_t g = sums.first[begin]; g < sums.first[end]; ++g) sum += double(partial[g]);
  return sum;
}

template <typename T>
std::vector<double> sums_of_squares(const std::vector<const Tensor<T>*>& tensors) {
  const SquareSums<T> sums = enqueue_sums_of_squares(tensors);
  return tensor_sums(sums, sums.partial.empty() ? std::vector<T>() : sums.partial.download());
}

template <typename T>
double sum_of_squares(const Tensor<T>& tensor) {
  return sums_of_squares<T>({&tensor}).front();
}

template <typename T>
double global_grad_norm(const ParameterList<T>& parameters) {
  std::vector<const Tensor<T>*> gradients;
  for (const auto* p : parameters) gradients.push_back(&p->grad);
  const SquareSums<T> sums = enqueue_sums_of_squares(gradients);
  if (sums.partial.empty()) return 0.0;
  return std::sqrt(range_sum(sums, sums.partial.download(), 0, gradients.size()));  // training_step's order
}

template <typename T>
void clip_to_norm(const ParameterList<T>& parameters, double norm, double max_norm) {
  if (!(max_norm > 0)) fail("gradient clipping: max_norm must be positive, got {}", max_norm);
  if (!std::isfinite(norm)) return;  // the caller reports non-finite gradients; scaling would hide them
  const double coefficient = max_norm / (norm + 1e-6);
  if (coefficient < 1.0)
    for (auto* p : parameters) scale(static_cast<T>(coefficient), p->grad, p->grad);
}

template <typename T>
double clip_grad_norm(const ParameterList<T>& parameters, double max_norm) {
  const double norm = global_grad_norm(parameters);
  clip_to_norm(parameters, norm, max_norm);
  return norm;
}

template <typename T>
ParameterList<T> parameters_with_prefix(const ParameterList<T>& parameters, const std::string& prefix) {
  ParameterList<T> selected;
  for (auto* p : parameters)
    if (p->name.compare(0, prefix.size(), prefix) == 0) selected.push_back(p);
  if (selected.empty()) fail("no parameter name starts with '{}'", prefix);
  return selected;
}

#define MAGICVO_INSTANTIATE(T)                                                                      \
  template struct SquareSums<T>;                                                                   \
  template SquareSums<T> enqueue_sums_of_squares<T>(const std::vector<const Tensor<T>*>&, const SquareSums<T>*); \
  template std::vector<double> tensor_sums<T>(const SquareSums<T>&, const std::vector<T>&);        \
  template double range_sum<T>(const SquareSums<T>&, const std::vector<T>&, size_t, size_t);       \
  template double sum_of_squares<T>(const Tensor<T>&);                                             \
  template std::vector<double> sums_of_squares<T>(const std::vector<const Tensor<T>*>&);           \
  template double global_grad_norm<T>(const ParameterList<T>&);                                    \
  template double clip_grad_norm<T>(const ParameterList<T>&, double);                              \
  template void clip_to_norm<T>(const ParameterList<T>&, double, double);                          \
  template ParameterList<T> parameters_with_prefix<T>(const ParameterList<T>&, const std::string&);
MAGICVO_INSTANTIATE(float)
MAGICVO_INSTANTIATE(double)
#undef MAGICVO_INSTANTIATE

}  // namespace magicvo
