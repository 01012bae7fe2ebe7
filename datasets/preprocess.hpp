#pragma once
// Frames as the network sees them: decoded, converted to RGB (a grey frame gives three equal
// channels), brought to the configured size by the configured policy (area interpolation), scaled
// to [0, 1], and normalised per channel with the mean and standard deviation of the training split. The statistics are computed once, cached beside the data and
// stored with the model, so evaluation uses the same numbers.
#include <array>
#include <string>
#include <vector>

#include "core/enum_names.hpp"
#include "datasets/kitti.hpp"

namespace magicvo {

// Frames are RGB: three channels from decoding to the model's input (model.frame_channels must be
// this), each with its own normalisation.
inline constexpr size_t kFrameChannels = 3;
using ChannelValues = std::array<double, kFrameChannels>;

// How a frame becomes the model's input (data.resize):
//   stretch  each axis scaled to the input's (the aspect ratio changes when the two differ);
//   crop     the largest centred window of the input's aspect ratio, scaled to the input.
enum class ResizePolicy { kStretch, kCrop };
inline constexpr EnumNames<ResizePolicy, 2> kResizePolicyNames{
    {{ResizePolicy::kStretch, "stretch"}, {ResizePolicy::kCrop, "crop"}}};
constexpr const auto& enum_names(ResizePolicy) { return kResizePolicyNames; }

struct FrameSize {
  size_t width = 640, height = 192;
  ResizePolicy resize = ResizePolicy::kStretch;
};

// What the policy does to a source of `source_width` x `source_height`: the window of the source
// it keeps (whole pixels) and the scale of each axis from that window to the input. A source pixel
// centre u maps to u' = (u - x + 0.5) * scale_x - 0.5 (OpenCV's resize), and so a pinhole camera's
// intrinsics become fx' = fx * scale_x, cx' = (cx - x + 0.5) * scale_x - 0.5, likewise in y.
struct ResizeGeometry {
  int x = 0, y = 0, width = 0, height = 0;
  double scale_x = 1, scale_y = 1;
};
ResizeGeometry resize_geometry(int source_width, int source_height, const FrameSize& size);
// The intrinsics (fx, fy, cx, cy in a 3x3 K) of the input the geometry makes.
Eigen::Matrix3d resized_intrinsics(const Eigen::Matrix3d& intrinsics, const ResizeGeometry& geometry);

// (3, H, W) float values in [0, 1], RGB; throws naming the file when it cannot be decoded.
std::vector<float> load_frame(const std::string& path, const FrameSize& size);
// The same from decoded pixels: `height` x `width` x 3 bytes, row-major, in RGB order when `rgb`,
// else OpenCV's BGR.
std::vector<float> prepare_frame(const uint8_t* pixels, int width, int height, bool rgb, const FrameSize& size);
// Frame `index` of a sequence, from its file or from its pixels in memory.
std::vector<float> sequence_frame(const KittiSequence& sequence, size_t index, const FrameSize& size);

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
