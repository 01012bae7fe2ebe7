#pragma once
// Frames as the network sees them: decoded, converted to RGB, resized to the configured size
// (area interpolation), scaled to [0, 1], and normalised per channel with the mean and standard
// deviation of the training split. The statistics are computed once, cached beside the data and
// stored with the model, so evaluation uses the same numbers.
#include <array>
#include <string>
#include <vector>

#include "datasets/kitti.hpp"

namespace magicvo {

// Frames are RGB: three channels from decoding to the model's input (model.frame_channels must be
// this), each with its own normalisation.
inline constexpr size_t kFrameChannels = 3;
using ChannelValues = std::array<double, kFrameChannels>;

struct FrameSize {
  size_t width = 640, height = 192;
};

// (3, H, W) float values in [0, 1], RGB; throws naming the file when it cannot be decoded.
std::vector<float> load_frame(const std::string& path, const FrameSize& size);

struct NormalizationStats {
  ChannelValues mean{0.5, 0.5, 0.5};
  ChannelValues std{0.25, 0.25, 0.25};
  size_t frames = 0;  // how many frames they were computed from
};

// In place: (x - mean[c]) / std[c] over a (3, H, W) frame.
void normalize_frame(std::vector<float>& frame, const NormalizationStats& stats);

// Per-channel statistics of the resized frames of `sequences`, from every `every`-th frame.
NormalizationStats compute_stats(const std::vector<KittiSequence>& sequences, const FrameSize& size, size_t every);

// The statistics for this split and size: read from the cache file beside the data when it is
// there, else computed and written there (<root>/magicvo_stats_<camera>_<H>x<W>_every<N>_<ids>.json).
NormalizationStats cached_stats(const std::string& root, const std::vector<KittiSequence>& sequences,
                                const FrameSize& size, size_t every = 5);
std::string stats_cache_path(const std::string& root, const std::vector<KittiSequence>& sequences,
                             const FrameSize& size, size_t every);

}  // namespace magicvo
