#pragma once
// Batches of windows for training and evaluation, prepared on a background thread: decoding,
// resizing and normalising run ahead of the device through a bounded queue, so in steady state
// the device does not wait for the disk (`magicvo bench data` measures it).
#include <condition_variable>
#include <deque>
#include <map>
#include <memory>
#include <mutex>
#include <string>
#include <thread>

#include "datasets/kitti.hpp"
#include "datasets/layouts.hpp"
#include "datasets/preprocess.hpp"
#include "datasets/windows.hpp"

namespace magicvo {

// A split: its sequences, opened and checked.
struct Split {
  std::string root;
  std::vector<KittiSequence> sequences;
};
// Opens and checks the sequences `ids` under `root`, each in its layout (poses required when
// `require_poses`).
Split open_split(const std::string& root, const std::vector<std::string>& ids, bool require_poses,
                 const SequenceSource& source = {});

struct Batch {
  size_t window_count = 0, steps = 0;  // B windows of T pairs (this process's share of the global batch)
  // Where this share sits in the global batch (data-parallel training): windows first ..
  // first + window_count - 1 of global_batch. One process: 0 and window_count.
  size_t first_in_batch = 0, global_batch = 0;
  std::vector<float> frames;       // (B, T+1, 3, H, W), normalised
  std::vector<float> targets;      // (B, T, 6) relative poses (empty when the split has no poses)
  std::vector<WindowRef> windows;
  uint64_t epoch = 0;
  bool last_in_epoch = false;
  LoaderPosition after;            // the loader's position once this batch is consumed
};

struct LoaderOptions {
  size_t batch = 1;
  size_t steps = 6;
  size_t stride = 6;
  uint64_t seed = 1;
  bool shuffle = true;
  size_t prefetch = 4;        // batches prepared ahead
  bool cache_frames = false;  // keep every preprocessed frame in memory after its first use
  // Data-parallel training: every process walks the same global batches of `batch` windows and
  // loads only its share of each (batch_share in lib/dist/communicator.hpp).
  int shard = 0, shards = 1;
  // Training augmentation: this share of the windows is mirrored left-right (every frame flipped,
  // each pair's motion mirrored: tx, yaw and roll change sign). Which ones follows from the seed,
  // the epoch and the window's place in the epoch, so a resumed or sharded run mirrors the same.
  double mirror = 0;
};

// The relative pose a left-right flip of both frames implies: S·T·S with S = diag(-1, 1, 1), in the
// (tx, ty, tz, rx, ry, rz) form of R = Ry(ry)·Rx(rx)·Rz(rz): (-tx, ty, tz, rx, -ry, -rz).
PoseVector mirrored_pose(const PoseVector& v);
// Whether window `window` of `epoch` is mirrored, for a share `mirror` of the windows.
bool window_mirrored(uint64_t seed, uint64_t epoch, uint64_t window, double mirror);

class WindowLoader {
 public:
  WindowLoader(std::shared_ptr<const Split> split, FrameSize size, NormalizationStats stats, LoaderOptions options,
               LoaderPosition start = {});
  ~WindowLoader();
  WindowLoader(const WindowLoader&) = delete;
  WindowLoader& operator=(const WindowLoader&) = delete;

  size_t windows_per_epoch() const { return sampler_.windows_per_epoch(); }
  size_t batches_per_epoch() const;
  // The next batch; blocks until it is ready. Errors of the background thread (a bad image)
  // are raised here.
  Batch next();
  // The position after the batches handed out so far: save it with a checkpoint.
  LoaderPosition position() const { return position_; }
  // Seconds next() spent waiting for the background thread, in total.
  double waited_seconds() const { return waited_; }

  // Prepares one batch synchronously (also what the background thread runs).
  Batch prepare(LoaderPosition at) const;

 private:
  std::vector<float> frame(size_t sequence, size_t index) const;
  // The sampler's order for `epoch`, shuffled once per epoch rather than once per batch.
  std::shared_ptr<const std::vector<WindowRef>> epoch_order(uint64_t epoch) const;
  void run();

  std::shared_ptr<const Split> split_;
  FrameSize size_;
  NormalizationStats stats_;
  LoaderOptions options_;
  WindowSampler sampler_;
  LoaderPosition position_;

  mutable std::mutex cache_mutex_;
  mutable std::map<std::pair<size_t, size_t>, std::shared_ptr<const std::vector<float>>> cache_;
  mutable std::mutex order_mutex_;
  mutable uint64_t order_epoch_ = 0;
  mutable std::shared_ptr<const std::vector<WindowRef>> order_;

  std::mutex mutex_;
  std::condition_variable ready_, space_;
  std::deque<Batch> queue_;
  std::string error_;
  bool stop_ = false;
  double waited_ = 0;
  std::thread worker_;
};

}  // namespace magicvo
