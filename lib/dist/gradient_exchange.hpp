#pragma once
// The data-parallel half of a training step (trainers/training_step.cpp): the gradients of the
// ranks' shares of a global batch summed, so that every rank holds the global batch's gradient
// and applies the same update; and the ranks' loss terms gathered, in window order.
//
// Gradients travel in buckets of consecutive parameters, in the order backward finishes them (the
// head, the Bi-LSTM, the encoder's layers from the last), as PyTorch's DistributedDataParallel
// does. With overlap on, a bucket's exchange runs on a thread of its own as soon as backward has
// enqueued its last gradient, while backward goes on with the layers below; with it off, every
// bucket is exchanged after backward. Either way each element is summed in rank order
// (Communicator::sum_in_rank_order), so the result has the same bits on every rank and in every run.
#include <condition_variable>
#include <deque>
#include <mutex>
#include <thread>
#include <unordered_map>

#include "core/philox.hpp"
#include "dist/communicator.hpp"
#include "layers/parameter.hpp"

namespace magicvo {

struct ExchangeOptions {
  size_t bucket_bytes = 25u << 20;  // DDP's default bucket
  bool overlap = true;
};

template <typename T>
class GradientExchange {
 public:
  // `parameters`: those trained, in the model's order.
  GradientExchange(Communicator& world, const ParameterList<T>& parameters, ExchangeOptions options);
  ~GradientExchange();
  GradientExchange(const GradientExchange&) = delete;
  GradientExchange& operator=(const GradientExchange&) = delete;

  Communicator& world() { return *world_; }
  size_t bucket_count() const { return buckets_.size(); }

  // For MagicVO::backward: these parameters' gradients are enqueued.
  void ready(const ParameterList<T>& parameters);
  GradientsReady<T> ready_callback() {
    return [this](const ParameterList<T>& parameters) { ready(parameters); };
  }
  // After backward: every gradient summed over the ranks and written back to the device (enqueued).
  void finish();

  // The loss terms of the global batch, in window order (rank 0's windows first), on the host and
  // on the device; and the random stream where rank 0's forward pass left it (a rank without a
  // window in this batch drew nothing). Reads `local` back: the step's one wait before its end.
  const Tensor<T>& gather_loss_terms(const Tensor<T>& local, RandomStream& stream, std::vector<T>& host);

  // Time spent, over all steps so far: summing (on whichever thread does it), and waiting in
  // finish() for sums still running when backward was done (the part overlap did not hide).
  double exchange_seconds() const { return exchange_seconds_; }
  double exposed_seconds() const { return exposed_seconds_; }

 private:
  struct Bucket {
    std::vector<Parameter<T>*> parameters;  // in backward's order
    size_t elements = 0;
    std::vector<T> host;
    size_t waiting = 0;      // parameters not yet ready in this step
    cl::Event downloaded;    // the last read of the bucket's gradients
  };
  void launch_ready_buckets();
  void exchange(Bucket& bucket);
  void run();

  Communicator* world_;
  ExchangeOptions options_;
  std::vector<Bucket> buckets_;
  std::unordered_map<const Parameter<T>*, size_t> bucket_of_;
  size_t launched_ = 0;  // buckets whose download is enqueued, in order

  // The exchange thread (overlap on): buckets to sum, in order.
  std::thread thread_;
  std::mutex mutex_;
  std::condition_variable wake_, done_;
  std::deque<size_t> queue_;
  size_t summed_ = 0;
  bool stop_ = false;
  std::string error_;

  std::vector<T> terms_host_;
  std::vector<uint8_t> record_;
  Tensor<T> terms_device_;
  double exchange_seconds_ = 0, exposed_seconds_ = 0;
};

extern template class GradientExchange<float>;
extern template class GradientExchange<double>;

}  // namespace magicvo
