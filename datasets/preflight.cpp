#include "datasets/preflight.hpp"

#include <unistd.h>

#include <opencv2/imgcodecs.hpp>

#include <array>
#include <filesystem>
#include <fstream>

#include "core/error.hpp"
#include "io/input_file.hpp"
#include "io/output_file.hpp"

namespace magicvo {

namespace fs = std::filesystem;

namespace {

uint32_t big_endian(const unsigned char* bytes) {
  return uint32_t(bytes[0]) << 24 | uint32_t(bytes[1]) << 16 | uint32_t(bytes[2]) << 8 | uint32_t(bytes[3]);
}

// FNV-1a, 64 bits: a fingerprint, not a defence against anyone.
void mix(uint64_t& hash, const void* data, size_t size) {
  const auto* bytes = static_cast<const unsigned char*>(data);
  for (size_t i = 0; i < size; ++i) hash = (hash ^ bytes[i]) * 0x100000001b3ull;
}

}  // namespace

ImageHeader read_image_header(const std::string& path) {
  check_regular_input(path, "image");  // a FIFO named like a frame would block the check for ever
  std::ifstream file(path, std::ios::binary);
  if (!file) fail_as<DataError>("{}: cannot open the image", path);
  std::array<unsigned char, 33> head{};
  file.read(reinterpret_cast<char*>(head.data()), head.size());
  static const unsigned char kSignature[8] = {0x89, 'P', 'N', 'G', '\r', '\n', 0x1a, '\n'};
  if (file.gcount() == std::streamsize(head.size()) && std::equal(kSignature, kSignature + 8, head.begin())) {
    if (std::string(head.begin() + 12, head.begin() + 16) != "IHDR")
      fail_as<DataError>("{}: not a valid PNG (no IHDR chunk first)", path);
    ImageHeader header;
    header.width = int(big_endian(&head[16]));
    header.height = int(big_endian(&head[20]));
    header.bit_depth = head[24];
    const int colour_type = head[25];
    header.channels = colour_type == 0 ? 1 : colour_type == 2 ? 3 : colour_type == 3 ? 3 : colour_type == 4 ? 2
                                                                                                              : colour_type == 6 ? 4 : 0;
    if (header.channels == 0 || header.width <= 0 || header.height <= 0)
      fail_as<DataError>("{}: not a valid PNG (colour type {}, size {}x{})", path, colour_type, header.width, header.height);
    // The last chunk of every complete PNG: length 0, "IEND", its CRC.
    static const unsigned char kEnd[12] = {0, 0, 0, 0, 'I', 'E', 'N', 'D', 0xae, 0x42, 0x60, 0x82};
    std::array<unsigned char, 12> tail{};
    file.seekg(-12, std::ios::end);
    file.read(reinterpret_cast<char*>(tail.data()), tail.size());
    if (file.gcount() != 12 || !std::equal(kEnd, kEnd + 12, tail.begin()))
      fail_as<DataError>("{}: truncated PNG (it does not end with the IEND chunk)", path);
    return header;
  }
  const cv::Mat image = cv::imread(path, cv::IMREAD_UNCHANGED);
  if (image.empty()) fail_as<DataError>("{}: cannot decode the image (not a PNG, and OpenCV cannot read it)", path);
  return {image.cols, image.rows, image.channels(), image.depth() == CV_16U ? 16 : 8};
}

size_t check_frames_match(const std::vector<std::string>& images) {
  if (images.empty()) return 0;
  const ImageHeader first = read_image_header(images.front());
  for (size_t i = 1; i < images.size(); ++i) {  // each file read once, the first above
    const ImageHeader header = read_image_header(images[i]);
    if (!(header == first))
      fail_as<DataError>("{}: image is {}x{} with {} channel(s) of {} bits; the sequence's first ({}) is {}x{} with {} of {} bits",
           images[i], header.width, header.height, header.channels, header.bit_depth, images.front(), first.width,
           first.height, first.channels, first.bit_depth);
  }
  return images.size();
}

size_t preflight_images(const std::vector<KittiSequence>& sequences, const std::string& cache_folder) {
  uint64_t fingerprint = 0xcbf29ce484222325ull;
  std::string ids;
  for (const auto& s : sequences) {
    ids += (ids.empty() ? "" : "-") + s.id;
    for (const auto& path : s.images) {
      std::error_code error;
      const uintmax_t size = fs::file_size(path, error);
      if (error) fail_as<DataError>("{}: cannot read the image ({})", path, error.message());
      const auto modified = fs::last_write_time(path, error).time_since_epoch().count();
      mix(fingerprint, path.data(), path.size());
      mix(fingerprint, &size, sizeof(size));
      mix(fingerprint, &modified, sizeof(modified));
    }
  }
  const std::string camera = sequences.empty() ? "" : sequences.front().camera;
  if (ids.size() > 64) {  // a long split is named by a hash of its ids, to keep the file name short
    uint64_t hash = 0xcbf29ce484222325ull;
    mix(hash, ids.data(), ids.size());
    ids = fmt::format("{:016x}", hash);
  }
  const fs::path record = fs::path(cache_folder) / fmt::format("magicvo_checked_{}_{}.txt", camera, ids);
  const std::string expected = fmt::format("{:016x}", fingerprint);
  if (std::ifstream in(record); in) {
    std::string stored;
    in >> stored;
    if (stored == expected) return 0;
  }
  size_t read = 0;
  for (const auto& s : sequences) read += check_frames_match(s.images);
  if (::access(record.parent_path().c_str(), W_OK) == 0)  // a read-only dataset is checked every time
    write_file(record.string(), expected + "\n", "image check record", false);
  return read;
}

}  // namespace magicvo
