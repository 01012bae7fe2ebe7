#pragma once
// The pre-flight pass over a split's images, before step 1 of a run or the first forward pass of
// an evaluation: every image's header (size, channels, bit depth) is read and compared with its
// sequence's first, and a PNG must end with its IEND chunk, so a missing, truncated or odd-sized
// frame deep in a sequence stops the run at once, naming the file, instead of mid-epoch (or being
// silently resized). Reading headers costs one small read per file; the result is remembered in a
// fingerprint file beside the data (names, sizes, modification times), so a second run over the
// same, unchanged files only lists them.
#include <string>
#include <vector>

#include "datasets/kitti.hpp"

namespace magicvo {

struct ImageHeader {
  int width = 0, height = 0;
  int channels = 0;   // 1 grey, 2 grey + alpha, 3 colour, 4 colour + alpha
  int bit_depth = 0;  // per channel
  bool operator==(const ImageHeader& o) const {
    return width == o.width && height == o.height && channels == o.channels && bit_depth == o.bit_depth;
  }
};

// A PNG's header from its IHDR chunk, checking that the file ends with IEND; any other format is
// decoded whole. Throws naming the file.
ImageHeader read_image_header(const std::string& path);

// Checks every image of `sequences`; returns how many headers were read (0 when the fingerprint in
// `cache_folder` matched). The fingerprint file is written when the folder is writable.
// Every frame's header equal to the first's (size, channels, bit depth), each file read once;
// returns how many were read. Frames of another size would be resized into the model's input
// without a word, and their motion with them.
size_t check_frames_match(const std::vector<std::string>& images);

size_t preflight_images(const std::vector<KittiSequence>& sequences, const std::string& cache_folder);

}  // namespace magicvo
