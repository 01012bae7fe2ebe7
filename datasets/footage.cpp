#include "datasets/footage.hpp"

#include <opencv2/imgcodecs.hpp>
#include <opencv2/videoio.hpp>

#include <algorithm>
#include <cctype>
#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <set>
#include <sstream>

#include "core/error.hpp"
#include "io/output_file.hpp"

namespace magicvo {

namespace fs = std::filesystem;

Crop parse_crop(const std::string& text) {
  Crop crop;
  char c1 = 0, c2 = 0, c3 = 0;
  std::istringstream in(text);
  in >> crop.x >> c1 >> crop.y >> c2 >> crop.width >> c3 >> crop.height;
  if (!in || c1 != ',' || c2 != ',' || c3 != ',' || !(in >> std::ws).eof() || crop.x < 0 || crop.y < 0 ||
      crop.width < 8 || crop.height < 8)
    fail_as<DataError>("--crop '{}': expected x,y,width,height in pixels (x, y >= 0; width, height >= 8)", text);
  return crop;
}

namespace {

// Natural order: runs of digits compare by value, the rest character by character.
bool natural_less(const std::string& a, const std::string& b) {
  size_t i = 0, j = 0;
  while (i < a.size() && j < b.size()) {
    if (std::isdigit(static_cast<unsigned char>(a[i])) && std::isdigit(static_cast<unsigned char>(b[j]))) {
      size_t ei = i, ej = j;
      while (ei < a.size() && std::isdigit(static_cast<unsigned char>(a[ei]))) ++ei;
      while (ej < b.size() && std::isdigit(static_cast<unsigned char>(b[ej]))) ++ej;
      const std::string da = a.substr(i, ei - i), db = b.substr(j, ej - j);
      const size_t za = da.find_first_not_of('0'), zb = db.find_first_not_of('0');
      const std::string va = za == std::string::npos ? "" : da.substr(za), vb = zb == std::string::npos ? "" : db.substr(zb);
      if (va.size() != vb.size()) return va.size() < vb.size();
      if (va != vb) return va < vb;
      if (da.size() != db.size()) return da.size() < db.size();  // "01" before "001": a fixed order
      i = ei, j = ej;
      continue;
    }
    if (a[i] != b[j]) return a[i] < b[j];
    ++i, ++j;
  }
  return a.size() - i < b.size() - j;
}

cv::Mat cropped(const cv::Mat& frame, const std::optional<Crop>& crop, const std::string& source) {
  if (!crop) return frame;
  if (crop->x + crop->width > frame.cols || crop->y + crop->height > frame.rows)
    fail_as<DataError>("{}: --crop {},{},{},{} reaches outside its {}x{} frames", source, crop->x, crop->y, crop->width,
         crop->height, frame.cols, frame.rows);
  return frame(cv::Rect(crop->x, crop->y, crop->width, crop->height)).clone();
}

std::string write_frame(const cv::Mat& frame, const std::string& folder, size_t index) {
  const std::string path = (fs::path(folder) / fmt::format("{:06d}.png", index)).string();
  write_image(path, frame, "frame", false);  // the run's own copy of its input: no fsync
  return path;
}

}  // namespace

std::vector<std::string> image_files_in(const std::string& folder) {
  static const std::set<std::string> extensions = {".png", ".jpg", ".jpeg", ".bmp", ".ppm",
                                                   ".pgm", ".tif", ".tiff", ".webp"};
  std::error_code error;
  if (!fs::is_directory(folder, error)) fail_as<DataError>("--images {}: not a folder", folder);
  std::vector<std::string> names;
  for (const auto& entry : fs::directory_iterator(folder)) {
    if (!entry.is_regular_file() || entry.path().filename().string().front() == '.') continue;  // hidden files too
    std::string extension = entry.path().extension().string();
    std::transform(extension.begin(), extension.end(), extension.begin(), [](unsigned char c) { return std::tolower(c); });
    if (extensions.count(extension)) names.push_back(entry.path().filename().string());
  }
  if (names.size() < 2) fail_as<DataError>("--images {}: {} image file(s); a sequence needs at least two", folder, names.size());
  std::sort(names.begin(), names.end(), natural_less);
  std::vector<std::string> paths;
  for (const auto& name : names) paths.push_back((fs::path(folder) / name).string());
  return paths;
}

Footage extract_video(const std::string& video, const std::string& folder, double fps, bool fps_given,
                      const std::optional<Crop>& crop) {
  std::error_code error;
  if (fs::is_directory(video, error)) fail_as<DataError>("--video {}: a folder, not a video file (a folder of frames is --images)", video);
  if (!fs::is_regular_file(video, error)) fail_as<DataError>("--video {}: no such file", video);
  cv::VideoCapture capture(video, cv::CAP_FFMPEG);
  if (!capture.isOpened()) fail_as<DataError>("--video {}: OpenCV's FFmpeg backend cannot open it", video);
  Footage footage;
  footage.source_fps = capture.get(cv::CAP_PROP_FPS);
  // Above the video's own rate every frame is taken, at that rate and not the one asked for.
  if (fps > 0 && footage.source_fps > 0 && fps > footage.source_fps * (1 + 1e-9)) {
    if (fps_given)
      fail_as<DataError>("--video {} runs at {:g} frames per second; --fps {:g} is above that (give at most {:g}, or 0 for every "
           "frame)", video, footage.source_fps, fps, footage.source_fps);
    fps = 0;
  }
  footage.taken_fps = fps;
  make_folders(folder, "the frames' folder");
  const double interval = fps > 0 ? 1.0 / fps : 0;
  double next = 0;  // the time of the next frame to take, in seconds
  for (cv::Mat frame; capture.read(frame);) {
    const size_t index = footage.decoded++;
    // Timestamps from the frame's position (the container's, when it gives one, else index / rate).
    double seconds = capture.get(cv::CAP_PROP_POS_MSEC) / 1000.0;
    if (!(seconds >= 0) && footage.source_fps > 0) seconds = double(index) / footage.source_fps;
    if (interval > 0 && seconds + 1e-6 < next) continue;
    next = (interval > 0 ? std::floor((seconds + 1e-6) / interval) + 1 : 0) * interval;
    footage.images.push_back(write_frame(cropped(frame, crop, video), folder, footage.images.size()));
    footage.times.push_back(seconds);
  }
  // A file cut short (a copy or download that stopped) decodes to its first part without an error:
  // the frames its container declares must come. A count the container does not store (MKV, WebM)
  // is estimated from its duration and rate, which can miss a frame at either end, or a few per
  // cent of them for a variable rate (a phone's): hence 2 frames or 3 %, whichever is more.
  const double declared = capture.get(cv::CAP_PROP_FRAME_COUNT);
  if (declared > 0 && double(footage.decoded) + std::max(2.0, 0.03 * declared) < declared)
    fail_as<DataError>("--video {}: {} of the {:.0f} frames its container declares decoded: the file is cut short or damaged "
         "(FFmpeg re-encodes what decodes: ffmpeg -i {} -c:v ffv1 whole.avi)",
         video, footage.decoded, declared, video);
  if (footage.images.size() < 2)
    fail_as<DataError>("--video {}: {} frame(s) decoded, {} taken at {} fps; a sequence needs at least two", video, footage.decoded,
         footage.images.size(), fps);
  return footage;
}

std::vector<double> times_from_names(const std::vector<std::string>& images) {
  std::vector<double> times;
  for (const auto& image : images) {
    const std::string stem = fs::path(image).stem().string();
    char* end = nullptr;
    const double value = std::strtod(stem.c_str(), &end);
    if (stem.empty() || *end != '\0' || !std::isfinite(value) || value < 0) return {};
    // An integer of fewer digits is a frame's number (KITTI's 000042.png), not a time.
    const bool integer = stem.find_first_not_of("0123456789") == std::string::npos;
    if (integer && stem.size() < 16) return {};
    const bool nanoseconds = integer;
    times.push_back(nanoseconds ? value * 1e-9 : value);
    if (times.size() > 1 && !(times.back() > times[times.size() - 2]))
      fail_as<DataError>("{}: its name is a time, {} s, that does not follow the frame before ({} s); frames named by time must "
           "sort in time", image, times.back(), times[times.size() - 2]);
  }
  return times;
}

Footage crop_images(const std::vector<std::string>& images, const std::string& folder, const std::optional<Crop>& crop) {
  Footage footage;
  footage.decoded = images.size();
  footage.times = times_from_names(images);
  if (!crop) {
    footage.images = images;
    return footage;
  }
  make_folders(folder, "the frames' folder");
  for (const auto& path : images) {
    const cv::Mat frame = cv::imread(path, cv::IMREAD_COLOR);
    if (frame.empty()) fail_as<DataError>("{}: cannot decode the image", path);
    footage.images.push_back(write_frame(cropped(frame, crop, path), folder, footage.images.size()));
  }
  return footage;
}

}  // namespace magicvo
