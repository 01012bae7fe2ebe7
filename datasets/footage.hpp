#pragma once
// A user's own footage for `magicvo predict`: a folder of images in any naming, or a video file
// (decoded by OpenCV's FFmpeg backend), turned into the frame files the model reads. The frames
// are then resized exactly as in training (datasets/preprocess.hpp).
#include <optional>
#include <string>
#include <vector>

namespace magicvo {

// A rectangle of the source frames, in pixels: the part the model sees.
struct Crop {
  int x = 0, y = 0, width = 0, height = 0;
};
// "x,y,width,height"; throws naming the option on anything else.
Crop parse_crop(const std::string& text);

// The image files of `folder` (.png, .jpg, .jpeg, .bmp, .ppm, .pgm, .tif, .tiff, .webp, any case)
// in natural order: digits compare as numbers, so frame_2 comes before frame_10. Throws when
// there are fewer than two.
std::vector<std::string> image_files_in(const std::string& folder);

struct Footage {
  std::vector<std::string> images;  // the frames to predict, in order
  double source_fps = 0;            // the video's frame rate (0: a folder of images)
  double taken_fps = 0;             // the rate the frames were taken at (0: every frame)
  size_t decoded = 0;               // frames read from the source
  // Each frame's time in seconds: a video's from its container; images' from their names where
  // every name is a time (TUM's 1305031102.175304.png, seconds with a fraction; EuRoC's
  // 1403636579763555584.png, integers of 16 digits or more, nanoseconds), else empty (a shorter
  // integer, KITTI's 000042.png, is a frame's number).
  std::vector<double> times;
};

// The times `images`' names give (see Footage::times), or none; throws naming the file where
// named times do not increase.
std::vector<double> times_from_names(const std::vector<std::string>& images);

// Every frame of `video` at `fps` frames per second (0: every frame; from a faster video, the
// frames nearest each 1/fps, by their timestamps), cropped, written losslessly as PNG into
// `folder`. An fps above the video's own rate is refused where `fps_given` (the user asked for
// that rate), else every frame is taken (a default rate above a slower video's). Throws naming the
// file when it is a folder, cannot be opened or holds fewer than two frames.
Footage extract_video(const std::string& video, const std::string& folder, double fps, bool fps_given,
                      const std::optional<Crop>& crop);

// `images` cropped into `folder` (as PNG), or as they are when there is no crop.
Footage crop_images(const std::vector<std::string>& images, const std::string& folder, const std::optional<Crop>& crop);

}  // namespace magicvo
