#include "dist/gradient_exchange.hpp"

#include <chrono>
#include <cstring>

#include "core/error.hpp"

namespace magicvo {

namespace {
double seconds_since(std::chrono::steady_clock::time_point start) {
  return std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
}
}  // namespace

template <typename T>
GradientExchange<T>::GradientExchange(Communicator& world, const ParameterList<T>& parameters, ExchangeOptions options)
    : world_(&world), options_(options) {
  // Buckets in the order backward finishes the parameters: the model's order reversed.
  for (size_t i = parameters.size(); i-- > 0;) {
    Parameter<T>* p = parameters[i];
    const size_t bytes = p->grad.numel() * sizeof(T);
    if (buckets_.empty() || (buckets_.back().elements * sizeof(T) + bytes > options_.bucket_bytes &&
                             !buckets_.back().parameters.empty()))
      buckets_.emplace_back();
    buckets_.back().parameters.push_back(p);
    buckets_.back().elements += p->grad.numel();
    bucket_of_[p] = buckets_.size() - 1;
  }
  for (auto& b : buckets_) {
    b.host.resize(b.elements);
    b.waiting = b.parameters.size();
  }
  if (options_.overlap && world_->distributed()) thread_ = std::thread([this] { run(); });
}

template <typename T>
GradientExchange<T>::~GradientExchange() {
  {
    std::lock_guard<std::mutex> lock(mutex_);
    stop_ = true;
  }
  wake_.notify_all();
  if (thread_.joinable()) thread_.join();
}

template <typename T>
void GradientExchange<T>::ready(const ParameterList<T>& parameters) {
  for (const Parameter<T>* p : parameters) {
    const auto found = bucket_of_.find(p);
    if (found == bucket_of_.end()) continue;  // not trained (a frozen encoder)
    Bucket& bucket = buckets_[found->second];
    if (bucket.waiting == 0) fail("gradient exchange: {} was reported ready twice in one step", p->name);
    --bucket.waiting;
  }
  if (options_.overlap) launch_ready_buckets();
}

// Downloads, in bucket order, every bucket whose gradients are all enqueued, and hands it to the
// exchange thread. In order: every rank must sum the same bucket at the same time.
template <typename T>
void GradientExchange<T>::launch_ready_buckets() {
  while (launched_ < buckets_.size() && buckets_[launched_].waiting == 0) {
    Bucket& bucket = buckets_[launched_];
    size_t at = 0;
    for (Parameter<T>* p : bucket.parameters) {
      const Tensor<T>& g = p->grad;
      g.context().queue().enqueueReadBuffer(g.buffer(), CL_FALSE, g.offset() * sizeof(T), g.numel() * sizeof(T),
                                            bucket.host.data() + at, nullptr, &bucket.downloaded);
      at += g.numel();
    }
    if (thread_.joinable()) {
      std::lock_guard<std::mutex> lock(mutex_);
      queue_.push_back(launched_);
      wake_.notify_all();
    }
    ++launched_;
  }
}

template <typename T>
void GradientExchange<T>::exchange(Bucket& bucket) {
  bucket.downloaded.wait();
  const auto start = std::chrono::steady_clock::now();
  world_->sum_in_rank_order(bucket.host.data(), bucket.elements,
                            fmt::format("summing the gradients of {}..{}", bucket.parameters.front()->name,
                                        bucket.parameters.back()->name));
  exchange_seconds_ += seconds_since(start);
}

template <typename T>
void GradientExchange<T>::run() {
  while (true) {
    size_t index = 0;
    {
      std::unique_lock<std::mutex> lock(mutex_);
      wake_.wait(lock, [this] { return stop_ || !queue_.empty(); });
      if (stop_) return;
      index = queue_.front();
      queue_.pop_front();
    }
    try {
      exchange(buckets_[index]);
    } catch (const std::exception& error) {
      std::lock_guard<std::mutex> lock(mutex_);
      error_ = error.what();
    }
    std::lock_guard<std::mutex> lock(mutex_);
    ++summed_;
    done_.notify_all();
  }
}

template <typename T>
void GradientExchange<T>::finish() {
  for (const auto& bucket : buckets_)
    if (bucket.waiting != 0)
      fail("gradient exchange: backward did not report {} of {}'s bucket", bucket.waiting,
           bucket.parameters.front()->name);
  launch_ready_buckets();
  if (thread_.joinable()) {
    const auto start = std::chrono::steady_clock::now();
    std::unique_lock<std::mutex> lock(mutex_);
    done_.wait(lock, [this] { return summed_ == buckets_.size(); });
    exposed_seconds_ += seconds_since(start);
    if (!error_.empty()) fail("{}", error_);
  } else {
    const auto start = std::chrono::steady_clock::now();
    for (auto& bucket : buckets_) exchange(bucket);
    exposed_seconds_ += seconds_since(start);
  }
  // Back to the device: the queue is in order, so the next step's downloads wait for these writes.
  for (auto& bucket : buckets_) {
    size_t at = 0;
    for (Parameter<T>* p : bucket.parameters) {
      Tensor<T>& g = p->grad;
      g.context().queue().enqueueWriteBuffer(g.buffer(), CL_FALSE, g.offset() * sizeof(T), g.numel() * sizeof(T),
                                             bucket.host.data() + at);
      at += g.numel();
    }
    bucket.waiting = bucket.parameters.size();
  }
  launched_ = 0;
  summed_ = 0;
}

template <typename T>
const Tensor<T>& GradientExchange<T>::gather_loss_terms(const Tensor<T>& local, RandomStream& stream,
                                                        std::vector<T>& host) {
  // This rank's record: the stream's offset, then its terms.
  const size_t count = local.empty() ? 0 : local.numel();
  record_.resize(sizeof(uint64_t) + count * sizeof(T));
  std::memcpy(record_.data(), &stream.offset, sizeof(uint64_t));
  if (count)
    local.context().queue().enqueueReadBuffer(local.buffer(), CL_TRUE, local.offset() * sizeof(T), count * sizeof(T),
                                              record_.data() + sizeof(uint64_t));
  const auto records = world_->gather_all(record_.data(), record_.size(), "gathering the loss terms");
  host.clear();
  uint64_t root_offset = 0;
  for (size_t r = 0; r < records.size(); ++r) {
    const auto& record = records[r];
    if (record.size() < sizeof(uint64_t) || (record.size() - sizeof(uint64_t)) % sizeof(T) != 0)
      fail("gathering the loss terms: rank {} sent {} bytes", r, record.size());
    uint64_t offset = 0;
    std::memcpy(&offset, record.data(), sizeof(uint64_t));
    const size_t terms = (record.size() - sizeof(uint64_t)) / sizeof(T);
    if (r == 0) root_offset = offset;
    // Every rank that had windows drew the global batch's numbers: the same offset, or a bug.
    if (terms > 0 && offset != root_offset)
      fail("data-parallel step: rank {}'s random stream is at {}, rank 0's at {} (their dropout masks differ)", r,
           offset, root_offset);
    const size_t at = host.size();
    host.resize(at + terms);
    std::memcpy(host.data() + at, record.data() + sizeof(uint64_t), terms * sizeof(T));
  }
  stream.offset = root_offset;
  if (host.empty()) fail("data-parallel step: no rank had a window");
  if (terms_device_.empty() || terms_device_.numel() != host.size())
    terms_device_ = Tensor<T>(local.empty() ? buckets_.front().parameters.front()->grad.context() : local.context(),
                              {host.size()});
  terms_host_ = host;  // the device copies from it while the step goes on
  terms_device_.context().queue().enqueueWriteBuffer(terms_device_.buffer(), CL_FALSE,
                                                     terms_device_.offset() * sizeof(T), host.size() * sizeof(T),
                                                     terms_host_.data());
  return terms_device_;
}

template class GradientExchange<float>;
template class GradientExchange<double>;

}  // namespace magicvo
