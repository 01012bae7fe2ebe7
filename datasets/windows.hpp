#pragma once
// Training samples: windows of T+1 consecutive frames (T frame pairs) from the sequences of a
// split, with a configurable stride between window starts; the order of an epoch is a seeded
// shuffle; batches of B windows. A loader position (epoch, windows consumed) can be saved and
// restored, so a resumed run sees exactly the remaining samples.
#include <cstddef>
#include <cstdint>
#include <string>
#include <vector>

namespace magicvo {

struct WindowRef {
  size_t sequence = 0;  // index into the split's sequences
  size_t start = 0;     // first frame; the window covers frames start .. start + T
  bool operator==(const WindowRef& other) const { return sequence == other.sequence && start == other.start; }
};

struct LoaderPosition {
  uint64_t epoch = 0;
  uint64_t window = 0;  // windows of this epoch already handed out
  bool operator==(const LoaderPosition& other) const { return epoch == other.epoch && window == other.window; }
};

class WindowSampler {
 public:
  // `frames` per sequence. Windows start at 0, stride, 2*stride, ... and, so that no pair of a
  // sequence is left out, one more window ends at the last frame when the stride leaves a tail.
  // Throws naming the sequence (by its id in `ids`, else its index) when it is shorter than one window.
  WindowSampler(const std::vector<size_t>& frames, size_t steps, size_t stride, uint64_t seed, bool shuffle,
                const std::vector<std::string>& ids = {});

  size_t steps() const { return steps_; }
  size_t windows_per_epoch() const { return windows_.size(); }
  // The order of epoch `epoch`: a Fisher-Yates shuffle seeded by (seed, epoch), or file order.
  std::vector<WindowRef> epoch_order(uint64_t epoch) const;

 private:
  size_t steps_;
  uint64_t seed_;
  bool shuffle_;
  std::vector<WindowRef> windows_;
};

}  // namespace magicvo
