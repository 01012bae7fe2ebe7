// `magicvo predict` on a user's own footage: a folder of images in any naming, a video (encoded
// here from a rendered sequence with OpenCV's VideoWriter), a frame rate to sample at, a crop. Each
// must give the trajectory that the same frames give in the KITTI layout: exactly where the frames
// reach the model unchanged, within the codec's loss where they do not (measured and printed).
#include <gtest/gtest.h>

#include <opencv2/imgcodecs.hpp>
#include <opencv2/videoio.hpp>

#include <cmath>
#include <fstream>
#include <random>
#include <regex>

#include "core/process.hpp"
#include "datasets/footage.hpp"
#include "datasets/kitti.hpp"
#include "test_support.hpp"
#include "trainer_support.hpp"
#include "trainers/trainer.hpp"

namespace magicvo {
namespace {

// A checkpoint of 3 steps of the tiny configuration, trained once per process.
const std::string& checkpoint() {
  static const std::string path = [] {
    TrainOptions train;
    train.config = kTinyConfig;
    train.data = dataset();
    train.out = (scratch("footage-run")).string();
    train.max_steps = 3;
    train.quiet = true;
    return run_training(train).last_checkpoint;
  }();
  return path;
}

fs::path sequence_01() { return fs::path(dataset()) / "sequences/01"; }

// `magicvo predict` of the checkpoint on `source` into `out`: its exit status, its output in `output`.
int run_predict(const std::string& source, const fs::path& out, std::string& output, const std::string& extra = "") {
  return run_command(fmt::format("'{}' predict --checkpoint '{}' {} --out '{}' {} 2>&1", MAGICVO_CLI_PATH, checkpoint(),
                                 source, out.string(), extra),
                     output);
}

std::string predict(const std::string& source, const fs::path& out, const std::string& extra = "") {
  std::string output;
  EXPECT_EQ(run_predict(source, out, output, extra), 0) << output;
  return output;
}

// The reference: sequence 01 in the KITTI layout.
std::string reference_trajectory(const fs::path& work) {
  predict(fmt::format("--sequence '{}'", sequence_01().string()), work / "reference.txt");
  return read_file(work / "reference.txt");
}

std::vector<cv::Mat> sequence_frames() {
  std::vector<cv::Mat> frames;
  for (const auto& path : image_files_in((sequence_01() / "image_2").string())) frames.push_back(cv::imread(path));
  return frames;
}

void encode(const fs::path& path, const std::string& codec, double fps, const std::vector<cv::Mat>& frames,
            int repeat = 1) {
  cv::VideoWriter writer(path.string(), cv::CAP_FFMPEG, cv::VideoWriter::fourcc(codec[0], codec[1], codec[2], codec[3]),
                         fps, frames.front().size());
  ASSERT_TRUE(writer.isOpened()) << "OpenCV's FFmpeg backend cannot write " << codec << " to " << path;
  for (const auto& frame : frames)
    for (int r = 0; r < repeat; ++r) writer.write(frame);
}

// The largest distance between corresponding positions, against the reference's length.
double relative_position_difference(const fs::path& a, const fs::path& b) {
  const auto x = read_poses_file(a.string()), y = read_poses_file(b.string());
  EXPECT_EQ(x.size(), y.size());
  double worst = 0, length = 0;
  for (size_t i = 0; i < std::min(x.size(), y.size()); ++i) {
    worst = std::max(worst, (x[i].block<3, 1>(0, 3) - y[i].block<3, 1>(0, 3)).norm());
    if (i) length += (x[i].block<3, 1>(0, 3) - x[i - 1].block<3, 1>(0, 3)).norm();
  }
  return worst / std::max(length, 1e-9);
}

TEST(Footage, ALosslessVideoGivesTheSequencesTrajectoryAndALossyOneComesClose) {
  const fs::path work = scratch("video");
  const std::string expected = reference_trajectory(work);
  const auto frames = sequence_frames();
  // FFV1 is lossless: the same pixels, the same trajectory.
  encode(work / "lossless.avi", "FFV1", 10, frames);
  const std::string said = predict(fmt::format("--video '{}'", (work / "lossless.avi").string()), work / "lossless.txt");
  EXPECT_EQ(read_file(work / "lossless.txt"), expected);
  EXPECT_NE(said.find("40 of its 40 frames"), std::string::npos) << said;
  EXPECT_NE(said.find("scale is the scale of its training data"), std::string::npos) << said;
  EXPECT_TRUE(fs::exists(work / "lossless_trajectory.png"));
  // Recorded at 30 fps (each frame three times) and taken at 10: the frame-rate sampling keeps one of each three.
  encode(work / "fast.avi", "FFV1", 30, frames, 3);
  predict(fmt::format("--video '{}' --fps 10", (work / "fast.avi").string()), work / "fast.txt");
  EXPECT_EQ(read_file(work / "fast.txt"), expected);
  // MJPEG loses detail: the trajectory moves by what the codec changed.
  encode(work / "lossy.avi", "MJPG", 10, frames);
  predict(fmt::format("--video '{}'", (work / "lossy.avi").string()), work / "lossy.txt");
  cv::VideoCapture decoded((work / "lossy.avi").string(), cv::CAP_FFMPEG);
  double psnr = 0;
  size_t count = 0;
  for (cv::Mat frame; decoded.read(frame) && count < frames.size(); ++count) psnr += cv::PSNR(frame, frames[count]);
  const double difference = relative_position_difference(work / "reference.txt", work / "lossy.txt");
  std::printf("MJPEG: mean PSNR %.1f dB over %zu frames; largest position difference %.4f %% of the trajectory's length\n",
              psnr / double(count), count, 100 * difference);
  EXPECT_EQ(count, frames.size());
  EXPECT_LT(difference, 0.05);  // a model of three steps, frames at 128x64: see the printed figure
}

// An --fps above the video's rate would take every frame, at the video's rate, not the one asked
// for: refused, naming both. The default, 10, on a slower video takes every frame and says so. A
// folder given as --video is named as one.
TEST(Footage, ARateAboveTheVideosIsRefusedAndAFolderIsNotAVideo) {
  const fs::path work = scratch("video-rates");
  const auto frames = sequence_frames();
  encode(work / "slow.avi", "FFV1", 5, frames);
  const fs::path poses = work / "poses.txt";
  std::string output;
  EXPECT_NE(run_predict(fmt::format("--video '{}' --fps 10", (work / "slow.avi").string()), poses, output), 0);
  EXPECT_NE(output.find("runs at 5 frames per second; --fps 10 is above that (give at most 5, or 0 for every frame)"),
            std::string::npos)
      << output;
  EXPECT_FALSE(fs::exists(poses));
  EXPECT_EQ(run_predict(fmt::format("--video '{}'", (work / "slow.avi").string()), poses, output), 0) << output;
  EXPECT_NE(output.find("40 of its 40 frames at 5 fps, taken at every frame"), std::string::npos) << output;
  EXPECT_NE(run_predict(fmt::format("--video '{}'", work.string()), poses, output), 0);
  EXPECT_NE(output.find("a folder, not a video file (a folder of frames is --images)"), std::string::npos) << output;
}

// A video cut short decodes to its first part without an error from OpenCV: "14 of its 14
// frames". Its container declares all 40, and fewer decoded is refused naming both counts.
TEST(Footage, AVideoCutShortIsRefusedNamingTheFramesItsContainerDeclares) {
  const fs::path work = scratch("video-cut");
  encode(work / "whole.avi", "FFV1", 10, sequence_frames());
  const std::string whole = read_file(work / "whole.avi");
  std::ofstream(work / "cut.avi", std::ios::binary).write(whole.data(), std::streamsize(whole.size() / 2));
  const fs::path poses = work / "poses.txt";
  std::string output;
  EXPECT_NE(run_predict(fmt::format("--video '{}'", (work / "cut.avi").string()), poses, output), 0);
  EXPECT_TRUE(std::regex_search(output, std::regex("--video .*cut.avi: [0-9]+ of the 40 frames its container declares "
                                                   "decoded: the file is cut short or damaged")))
      << output;
  EXPECT_FALSE(fs::exists(poses));
  EXPECT_EQ(run_predict(fmt::format("--video '{}'", (work / "whole.avi").string()), poses, output), 0) << output;
}

TEST(Footage, AFolderOfImagesInAnyNamingAndACropGiveTheSequencesTrajectory) {
  const fs::path work = scratch("images");
  const std::string expected = reference_trajectory(work);
  const auto frames = sequence_frames();
  // frame_1.jpg ... frame_40.jpg would sort 1, 10, 11, ... by text; written as PNG under .png names
  // with a border of 10 pixels that the crop removes.
  fs::create_directories(work / "mine");
  for (size_t i = 0; i < frames.size(); ++i) {
    cv::Mat framed;
    cv::copyMakeBorder(frames[i], framed, 10, 10, 10, 10, cv::BORDER_CONSTANT, cv::Scalar(0, 0, 255));
    ASSERT_TRUE(cv::imwrite((work / "mine" / fmt::format("frame_{}.png", i + 1)).string(), framed));
  }
  predict(fmt::format("--images '{}' --crop 10,10,{},{}", (work / "mine").string(), frames[0].cols, frames[0].rows),
          work / "mine.txt");
  EXPECT_EQ(read_file(work / "mine.txt"), expected);
  // Without the crop the border reaches the model: another trajectory.
  predict(fmt::format("--images '{}'", (work / "mine").string()), work / "uncropped.txt");
  EXPECT_NE(read_file(work / "uncropped.txt"), expected);
  // Mistakes are named.
  std::string output;
  EXPECT_NE(run_command(fmt::format("'{}' predict --checkpoint '{}' --images '{}' --crop 10,10,500,64 --out '{}' 2>&1",
                                    MAGICVO_CLI_PATH, checkpoint(), (work / "mine").string(), (work / "x.txt").string()),
                        output),
            0);
  EXPECT_NE(output.find("reaches outside its 148x84 frames"), std::string::npos) << output;
  EXPECT_NE(run_command(fmt::format("'{}' predict --checkpoint '{}' --video '{}' --out '{}' 2>&1", MAGICVO_CLI_PATH,
                                    checkpoint(), (work / "none.mp4").string(), (work / "x.txt").string()),
                        output),
            0);
  EXPECT_NE(output.find("none.mp4: no such file"), std::string::npos) << output;
}

TEST(Footage, NaturalOrderAndCropsAreParsed) {
  const fs::path work = scratch("names");
  for (const char* name : {"b10.png", "b2.png", "a1.jpg", "b02.PNG", "notes.txt"}) std::ofstream(work / name) << "x";
  std::vector<std::string> names;
  for (const auto& path : image_files_in(work.string())) names.push_back(fs::path(path).filename().string());
  EXPECT_EQ(names, (std::vector<std::string>{"a1.jpg", "b2.png", "b02.PNG", "b10.png"}));
  const Crop crop = parse_crop("4,5,64,32");
  EXPECT_EQ(crop.x, 4);
  EXPECT_EQ(crop.y, 5);
  EXPECT_EQ(crop.width, 64);
  EXPECT_EQ(crop.height, 32);
  EXPECT_NE(testing::error_of([] { parse_crop("4,5,64"); }).find("x,y,width,height"), std::string::npos);
  EXPECT_NE(testing::error_of([] { parse_crop("4,5,64,32,1"); }).find("x,y,width,height"), std::string::npos);
}

}  // namespace
}  // namespace magicvo
