#include "datasets/windows.hpp"

#include "core/error.hpp"
#include "core/random.hpp"

namespace magicvo {

WindowSampler::WindowSampler(const std::vector<size_t>& frames, size_t steps, size_t stride, uint64_t seed,
                             bool shuffle, const std::vector<std::string>& ids)
    : steps_(steps), seed_(seed), shuffle_(shuffle) {
  if (steps == 0) fail_as<DataError>("windows: T (frame pairs per window) must be at least 1");
  if (stride == 0) fail_as<DataError>("windows: the stride must be at least 1");
  for (size_t s = 0; s < frames.size(); ++s) {
    if (frames[s] < steps + 1)
      fail_as<DataError>("windows: sequence {} has {} frames, fewer than one window of T+1 = {} (data.steps = {})",
           s < ids.size() ? ids[s] : "#" + std::to_string(s), frames[s], steps + 1, steps);
    const size_t last_start = frames[s] - 1 - steps;
    size_t start = 0;
    for (; start <= last_start; start += stride) windows_.push_back({s, start});
    if (start - stride != last_start) windows_.push_back({s, last_start});
  }
  if (windows_.empty()) fail_as<DataError>("windows: the split has no sequence");
}

std::vector<WindowRef> WindowSampler::epoch_order(uint64_t epoch) const {
  std::vector<WindowRef> order = windows_;
  if (!shuffle_) return order;
  HostRandom random(seed_ * 0x9E3779B97F4A7C15ull + epoch * 0xBF58476D1CE4E5B9ull + 1);
  for (size_t i = order.size(); i > 1; --i) std::swap(order[i - 1], order[random.below(i)]);
  return order;
}

}  // namespace magicvo
