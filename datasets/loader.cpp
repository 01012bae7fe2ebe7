#include "datasets/loader.hpp"

#include <algorithm>
#include <chrono>

#include "core/error.hpp"
#include "core/process.hpp"
#include "dist/communicator.hpp"

namespace magicvo {

Split open_split(const std::string& root, const std::vector<std::string>& ids, bool require_poses,
                 const SequenceSource& source) {
  Split split{root, {}};
  for (const auto& id : ids) split.sequences.push_back(open_sequence(root, id, require_poses, source));
  return split;
}

namespace {
std::vector<size_t> frame_counts(const Split& split) {
  std::vector<size_t> counts;
  for (const auto& s : split.sequences) counts.push_back(s.frames());
  return counts;
}

LoaderPosition advance(LoaderPosition at, size_t batch, size_t per_epoch) {
  at.window += batch;
  if (at.window >= per_epoch) {
    ++at.epoch;
    at.window = 0;
  }
  return at;
}
std::vector<std::string> sequence_ids(const Split& split) {
  std::vector<std::string> ids;
  for (const auto& s : split.sequences) ids.push_back(s.id);
  return ids;
}
}  // namespace

WindowLoader::WindowLoader(std::shared_ptr<const Split> split, FrameSize size, NormalizationStats stats,
                           LoaderOptions options, LoaderPosition start)
    : split_(std::move(split)),
      size_(size),
      stats_(stats),
      options_(options),
      sampler_(frame_counts(*split_), options.steps, options.stride, options.seed, options.shuffle, sequence_ids(*split_)),
      position_(start) {
  if (options_.batch == 0) fail_as<DataError>("loader: the batch size must be at least 1");
  if (options_.shards < 1 || options_.shard < 0 || options_.shard >= options_.shards)
    fail_as<DataError>("loader: share {} of {} does not exist", options_.shard, options_.shards);
  if (start.window >= sampler_.windows_per_epoch())
    fail_as<DataError>("loader: position {} of epoch {} is past the epoch's {} windows (a checkpoint of another split?)",
         start.window, start.epoch, sampler_.windows_per_epoch());
  if (options_.cache_frames) {
    // The cache grows to every frame of the split during the first epoch: refused now if the host
    // cannot hold it (else it fills the memory half-way through an epoch, and the device's
    // allocations, host memory too on a CPU device, then fail inside PoCL).
    uint64_t frames = 0;
    for (const auto& s : split_->sequences) frames += s.frames();
    const uint64_t bytes = frames * kFrameChannels * size_.width * size_.height * sizeof(float);
    const uint64_t available = host_available_bytes();
    if (available > 0 && bytes > available)
      fail_as<DataError>("data.cache_frames: true would keep {} frames of {}x{} in memory, {:.1f} GiB; the host has {:.1f} GiB "
           "available (set data.cache_frames: false, or a smaller input size)",
           frames, size_.width, size_.height, double(bytes) / (1 << 30), double(available) / (1 << 30));
  }
  // The loader's batches in flight: those prefetched and the one being prepared.
  const uint64_t batch_bytes = uint64_t(options_.batch) * (options_.steps + 1) * kFrameChannels * size_.width *
                               size_.height * sizeof(float);
  const uint64_t in_flight = (options_.prefetch + 1) * batch_bytes, available = host_available_bytes();
  if (available > 0 && in_flight > available)
    fail_as<DataError>("loading frames: {} batches of {} windows of {} frames at {}x{} would take {:.1f} GiB of memory; the host has "
         "{:.1f} GiB available (a smaller data.prefetch, batch or input size would fit)",
         options_.prefetch + 1, options_.batch, options_.steps + 1, size_.width, size_.height,
         double(in_flight) / (1 << 30), double(available) / (1 << 30));
  // The prefetch thread starts at the first next(), so that nothing is read before whoever owns the
  // loader has checked the rest of the run (the trainer's memory plan).
}

WindowLoader::~WindowLoader() {
  {
    std::lock_guard<std::mutex> lock(mutex_);
    stop_ = true;
  }
  space_.notify_all();
  if (worker_.joinable()) worker_.join();
}

size_t WindowLoader::batches_per_epoch() const {
  return (sampler_.windows_per_epoch() + options_.batch - 1) / options_.batch;
}

std::vector<float> WindowLoader::frame(size_t sequence, size_t index) const {
  const auto key = std::make_pair(sequence, index);
  if (options_.cache_frames) {
    std::lock_guard<std::mutex> lock(cache_mutex_);
    auto found = cache_.find(key);
    if (found != cache_.end()) return *found->second;
  }
  std::vector<float> values = sequence_frame(split_->sequences[sequence], index, size_);
  normalize_frame(values, stats_);
  if (options_.cache_frames) {
    std::lock_guard<std::mutex> lock(cache_mutex_);
    cache_.emplace(key, std::make_shared<const std::vector<float>>(values));
  }
  return values;
}

std::shared_ptr<const std::vector<WindowRef>> WindowLoader::epoch_order(uint64_t epoch) const {
  std::lock_guard<std::mutex> lock(order_mutex_);
  if (!order_ || order_epoch_ != epoch) {
    order_ = std::make_shared<const std::vector<WindowRef>>(sampler_.epoch_order(epoch));
    order_epoch_ = epoch;
  }
  return order_;
}

PoseVector mirrored_pose(const PoseVector& v) {
  PoseVector m = v;
  m[0] = -v[0], m[4] = -v[4], m[5] = -v[5];
  return m;
}

bool window_mirrored(uint64_t seed, uint64_t epoch, uint64_t window, double mirror) {
  if (mirror <= 0) return false;
  // splitmix64 of the three: a fixed draw per window, whatever order the batches are prepared in.
  uint64_t z = seed * 0x9E3779B97F4A7C15ull + epoch * 0xBF58476D1CE4E5B9ull + window * 0x94D049BB133111EBull + 0x2545F4914F6CDD1Dull;
  z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ull;
  z = (z ^ (z >> 27)) * 0x94D049BB133111EBull;
  z ^= z >> 31;
  return double(z >> 11) * 0x1.0p-53 < mirror;
}

Batch WindowLoader::prepare(LoaderPosition at) const {
  const auto order_of_epoch = epoch_order(at.epoch);
  const std::vector<WindowRef>& order = *order_of_epoch;
  Batch batch;
  batch.epoch = at.epoch;
  batch.steps = options_.steps;
  const size_t end = std::min(order.size(), size_t(at.window + options_.batch));
  batch.global_batch = end - at.window;
  const BatchShare share = batch_share(batch.global_batch, options_.shard, options_.shards);
  batch.first_in_batch = share.first;
  batch.windows.assign(order.begin() + at.window + share.first, order.begin() + at.window + share.first + share.count);
  batch.window_count = batch.windows.size();
  batch.last_in_epoch = end == order.size();
  batch.after = advance(at, options_.batch, order.size());
  const size_t frame_size = kFrameChannels * size_.width * size_.height, steps = options_.steps;
  batch.frames.resize(batch.window_count * (steps + 1) * frame_size);
  bool with_poses = true;
  for (const auto& w : batch.windows) with_poses = with_poses && split_->sequences[w.sequence].poses.has_value();
  if (with_poses) batch.targets.resize(batch.window_count * steps * kPoseSize);
  for (size_t b = 0; b < batch.window_count; ++b) {
    const WindowRef& w = batch.windows[b];
    const bool mirror = window_mirrored(options_.seed, at.epoch, at.window + share.first + b, options_.mirror);
    for (size_t t = 0; t <= steps; ++t) {
      const auto values = frame(w.sequence, w.start + t);
      float* out = batch.frames.data() + (b * (steps + 1) + t) * frame_size;
      std::copy(values.begin(), values.end(), out);
      if (mirror)
        for (size_t row = 0; row < kFrameChannels * size_t(size_.height); ++row)
          std::reverse(out + row * size_.width, out + (row + 1) * size_.width);
    }
    if (!with_poses) continue;
    const auto& poses = *split_->sequences[w.sequence].poses;
    for (size_t t = 0; t < steps; ++t) {
      PoseVector v = pose_to_vector(relative_pose(poses[w.start + t], poses[w.start + t + 1]));
      if (mirror) v = mirrored_pose(v);
      for (size_t k = 0; k < kPoseSize; ++k) batch.targets[(b * steps + t) * kPoseSize + k] = float(v[k]);
    }
  }
  return batch;
}

void WindowLoader::run() {
  LoaderPosition at = position_;
  while (true) {
    {
      std::unique_lock<std::mutex> lock(mutex_);
      space_.wait(lock, [this] { return stop_ || queue_.size() < options_.prefetch; });
      if (stop_) return;
    }
    Batch batch;
    try {
      batch = prepare(at);
    } catch (const std::exception& error) {
      std::lock_guard<std::mutex> lock(mutex_);
      error_ = error.what();
      ready_.notify_all();
      return;
    }
    at = batch.after;
    std::lock_guard<std::mutex> lock(mutex_);
    queue_.push_back(std::move(batch));
    ready_.notify_all();
  }
}

Batch WindowLoader::next() {
  Batch batch;
  if (options_.prefetch > 0 && !worker_.joinable()) worker_ = std::thread([this] { run(); });
  if (options_.prefetch == 0) {
    batch = prepare(position_);
  } else {
    const auto start = std::chrono::steady_clock::now();
    std::unique_lock<std::mutex> lock(mutex_);
    ready_.wait(lock, [this] { return !queue_.empty() || !error_.empty(); });
    waited_ += std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
    // The loader serves training, validation, eval and predict alike: it says what it was reading.
    if (queue_.empty()) fail_as<DataError>("loading frames: {}", error_);
    batch = std::move(queue_.front());
    queue_.pop_front();
    space_.notify_all();
  }
  position_ = batch.after;
  return batch;
}

}  // namespace magicvo
