#include "datasets/preprocess.hpp"

#include <unistd.h>

#include <nlohmann/json.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include <cmath>
#include <filesystem>
#include <fstream>

#include "core/error.hpp"
#include "io/output_file.hpp"

namespace magicvo {

ResizeGeometry resize_geometry(int source_width, int source_height, const FrameSize& size) {
  ResizeGeometry g{0, 0, source_width, source_height, 1, 1};
  if (size.resize == ResizePolicy::kCrop) {
    // The input's aspect ratio, rounded to whole pixels, centred (the odd pixel left at the end).
    const double aspect = double(size.width) / double(size.height);
    if (double(source_width) / double(source_height) > aspect)
      g.width = std::max(1, int(std::lround(double(source_height) * aspect)));
    else
      g.height = std::max(1, int(std::lround(double(source_width) / aspect)));
    g.x = (source_width - g.width) / 2;
    g.y = (source_height - g.height) / 2;
  }
  g.scale_x = double(size.width) / double(g.width);
  g.scale_y = double(size.height) / double(g.height);
  return g;
}

Eigen::Matrix3d resized_intrinsics(const Eigen::Matrix3d& k, const ResizeGeometry& g) {
  Eigen::Matrix3d out = k;
  out(0, 0) = k(0, 0) * g.scale_x;
  out(1, 1) = k(1, 1) * g.scale_y;
  out(0, 1) = k(0, 1) * g.scale_x;
  out(0, 2) = (k(0, 2) - g.x + 0.5) * g.scale_x - 0.5;
  out(1, 2) = (k(1, 2) - g.y + 0.5) * g.scale_y - 0.5;
  return out;
}

namespace {
// `image`: 8-bit, 3 channels, channel `red` first-or-last as `rgb` says.
std::vector<float> prepare(cv::Mat image, bool rgb, const FrameSize& size) {
  const ResizeGeometry g = resize_geometry(image.cols, image.rows, size);
  if (g.width != image.cols || g.height != image.rows) image = image(cv::Rect(g.x, g.y, g.width, g.height));
  cv::Mat resized;
  if (image.cols != int(size.width) || image.rows != int(size.height))
    cv::resize(image, resized, cv::Size(int(size.width), int(size.height)), 0, 0, cv::INTER_AREA);
  else
    resized = image;
  const size_t area = size.width * size.height;
  std::vector<float> frame(kFrameChannels * area);
  for (int y = 0; y < resized.rows; ++y) {
    const cv::Vec3b* row = resized.ptr<cv::Vec3b>(y);
    for (int x = 0; x < resized.cols; ++x) {
      const size_t p = size_t(y) * size.width + x;
      for (size_t c = 0; c < kFrameChannels; ++c)
        frame[c * area + p] = row[x][rgb ? c : 2 - c] * (1.0f / 255.0f);  // BGR -> RGB where needed
    }
  }
  return frame;
}
}  // namespace

std::vector<float> load_frame(const std::string& path, const FrameSize& size) {
  cv::Mat image = cv::imread(path, cv::IMREAD_COLOR);
  if (image.empty()) fail_as<DataError>("{}: cannot decode the image (unreadable or truncated PNG)", path);
  return prepare(image, false, size);
}

std::vector<float> prepare_frame(const uint8_t* pixels, int width, int height, bool rgb, const FrameSize& size) {
  // A header over the caller's bytes: nothing is copied before the crop and resize.
  return prepare(cv::Mat(height, width, CV_8UC3, const_cast<uint8_t*>(pixels)), rgb, size);
}

std::vector<float> sequence_frame(const KittiSequence& sequence, size_t index, const FrameSize& size) {
  if (const auto& p = sequence.pixels) return prepare_frame(p->frame(index), int(p->width), int(p->height), true, size);
  return load_frame(sequence.images[index], size);
}

void normalize_frame(std::vector<float>& frame, const NormalizationStats& stats) {
  const size_t area = frame.size() / kFrameChannels;
  for (size_t c = 0; c < kFrameChannels; ++c) {
    const float mean = float(stats.mean[c]), inverse = float(1.0 / stats.std[c]);
    for (size_t p = 0; p < area; ++p) frame[c * area + p] = (frame[c * area + p] - mean) * inverse;
  }
}

NormalizationStats compute_stats(const std::vector<KittiSequence>& sequences, const FrameSize& size, size_t every) {
  if (every == 0) every = 1;
  ChannelValues sum{0, 0, 0}, squares{0, 0, 0};
  double count = 0;
  NormalizationStats stats;
  for (const auto& s : sequences)
    for (size_t i = 0; i < s.frames(); i += every) {
      const auto frame = sequence_frame(s, i, size);
      const size_t area = frame.size() / kFrameChannels;
      for (size_t c = 0; c < kFrameChannels; ++c)
        for (size_t p = 0; p < area; ++p) {
          const double v = frame[c * area + p];
          sum[c] += v;
          squares[c] += v * v;
        }
      count += double(area);
      ++stats.frames;
    }
  if (stats.frames == 0) fail_as<DataError>("normalisation statistics: the training split has no frames");
  for (size_t c = 0; c < kFrameChannels; ++c) {
    stats.mean[c] = sum[c] / count;
    stats.std[c] = std::sqrt(std::max(squares[c] / count - stats.mean[c] * stats.mean[c], 1e-12));
    if (stats.std[c] < 1e-4) fail_as<DataError>("normalisation statistics: channel {} of the training frames is constant", c);
  }
  return stats;
}

std::string stats_cache_path(const std::string& root, const std::vector<KittiSequence>& sequences,
                             const FrameSize& size, size_t every) {
  // Everything the statistics depend on: camera, size, sampling and the frames of each sequence.
  std::string ids;
  for (const auto& s : sequences) ids += (ids.empty() ? "" : "-") + s.id + "n" + std::to_string(s.frames());
  const std::string camera = sequences.empty() ? "" : sequences.front().camera;
  return (std::filesystem::path(root) /
          fmt::format("magicvo_stats_{}_{}x{}{}_every{}_{}.json", camera, size.height, size.width,
                      size.resize == ResizePolicy::kStretch ? "" : "_crop", every, ids))
      .string();
}

NormalizationStats cached_stats(const std::string& root, const std::vector<KittiSequence>& sequences,
                                const FrameSize& size, size_t every) {
  const std::string path = stats_cache_path(root, sequences, size, every);
  if (std::ifstream file(path); file) {
    try {
      const auto json = nlohmann::json::parse(file);
      NormalizationStats stats;
      for (size_t c = 0; c < kFrameChannels; ++c) {
        stats.mean[c] = json.at("mean").at(c).get<double>();
        stats.std[c] = json.at("std").at(c).get<double>();
      }
      stats.frames = json.at("frames").get<size_t>();
      return stats;
    } catch (const nlohmann::json::exception& error) {
      fail_as<DataError>("{}: a broken statistics cache ({}); delete it to recompute", path, error.what());
    }
  }
  const NormalizationStats stats = compute_stats(sequences, size, every);
  nlohmann::json json = {{"mean", stats.mean}, {"std", stats.std}, {"frames", stats.frames},
                         {"size", {size.height, size.width}}};
  if (::access(std::filesystem::path(path).parent_path().c_str(), W_OK) != 0)
    return stats;  // a read-only dataset folder: the numbers are used without caching them
  write_file(path, json.dump(2) + "\n", "statistics cache");
  return stats;
}

}  // namespace magicvo
