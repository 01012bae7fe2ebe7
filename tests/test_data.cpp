// The KITTI reader on rendered sequences, every bad input it must name, windows and shuffling,
// the loader's saved position, normalisation statistics and the renderer's determinism.
#include <gtest/gtest.h>
#include <opencv2/imgcodecs.hpp>

#include <filesystem>
#include <fstream>
#include <set>

#include "trainers/config.hpp"
#include "core/error.hpp"
#include "datasets/kitti.hpp"
#include "datasets/layouts.hpp"
#include "datasets/preflight.hpp"
#include "datasets/loader.hpp"
#include "datasets/preprocess.hpp"
#include "datasets/synth.hpp"
#include "datasets/synth/street_probes.hpp"
#include "datasets/windows.hpp"
#include "test_support.hpp"

namespace magicvo {
namespace {

namespace fs = std::filesystem;

using testing::error_of;

// Two rendered sequences, made once per test process.
const fs::path& rendered_root() {
  static const fs::path root = [] {
    const fs::path r = fs::temp_directory_path() / ("magicvo-data-" + std::to_string(::getpid()));
    fs::remove_all(r);
    render_sequence(r.string(), "00", generate_car_trajectory({23, 1, 10.0}), {48, 24, 1, 1, 2});
    render_sequence(r.string(), "01", generate_car_trajectory({17, 2, 10.0}), {48, 24, 2, 1, 2});
    return r;
  }();
  return root;
}

// A copy of the rendered dataset to damage.
fs::path damaged_copy(const std::string& name) {
  const fs::path copy = fs::temp_directory_path() / ("magicvo-damaged-" + name + "-" + std::to_string(::getpid()));
  fs::remove_all(copy);
  fs::copy(rendered_root(), copy, fs::copy_options::recursive);
  return copy;
}

TEST(KittiReader, ReadsARenderedSequence) {
  const KittiSequence s = open_sequence(rendered_root().string(), "00", true);
  EXPECT_EQ(s.frames(), 23u);
  EXPECT_EQ(s.width, 48);
  EXPECT_EQ(s.height, 24);
  ASSERT_TRUE(s.poses.has_value());
  const auto generated = generate_car_trajectory({23, 1, 10.0});
  for (size_t i = 0; i < 23; ++i) EXPECT_LT(((*s.poses)[i] - generated[i]).cwiseAbs().maxCoeff(), 1e-6) << i;
  EXPECT_NEAR(s.times[10], 1.0, 1e-9);
  EXPECT_LT((s.projection - kitti_projection(48, 24)).cwiseAbs().maxCoeff(), 1e-9);
  EXPECT_NO_THROW(check_images(s));
  EXPECT_EQ(fs::path(s.images[3]).filename(), "000003.png");
}

TEST(KittiReader, SequencesWithoutPosesAreReadableForPrediction) {
  const fs::path root = damaged_copy("noposes");
  fs::remove(root / "poses" / "01.txt");
  const KittiSequence s = open_sequence(root.string(), "01", /*require_poses=*/false);
  EXPECT_FALSE(s.poses.has_value());
  EXPECT_EQ(s.frames(), 17u);
  const std::string message = error_of([&] { open_sequence(root.string(), "01", true); });
  EXPECT_NE(message.find("poses/01.txt: missing"), std::string::npos) << message;
  fs::remove_all(root);
}

TEST(KittiReader, BadInputIsNamedWithFileAndLine) {
  const fs::path root = damaged_copy("bad");
  const std::string poses = (root / "poses" / "00.txt").string();
  auto lines_of = [](const std::string& path) {
    std::ifstream file(path);
    std::vector<std::string> lines;
    for (std::string line; std::getline(file, line);) lines.push_back(line);
    return lines;
  };
  auto write_lines = [](const std::string& path, const std::vector<std::string>& lines) {
    std::ofstream file(path);
    for (const auto& line : lines) file << line << "\n";
  };
  const auto original = lines_of(poses);
  auto open = [&] { return error_of([&] { open_sequence(root.string(), "00", true); }); };

  EXPECT_NE(error_of([] { open_sequence("/nonexistent/kitti", "00", true); }).find("/nonexistent/kitti"),
            std::string::npos);
  EXPECT_NE(error_of([&] { open_sequence(root.string(), "07", true); }).find("sequences/07"), std::string::npos);

  write_lines(poses, std::vector<std::string>(original.begin(), original.end() - 2));  // short
  EXPECT_NE(open().find("00.txt: 21 poses for 23 images"), std::string::npos) << open();
  auto longer = original;
  longer.push_back(original.back());
  write_lines(poses, longer);  // more poses than images
  EXPECT_NE(open().find("24 poses for 23 images"), std::string::npos) << open();
  auto nan = original;
  nan[4] = "1 0 0 nan 0 1 0 0 0 0 1 0";
  write_lines(poses, nan);
  EXPECT_NE(open().find("00.txt:5: field 4 is not finite: 'nan'"), std::string::npos) << open();
  auto text = original;
  text[6] = "1 0 0 0 0 1 0 x0.5 0 0 1 0";
  write_lines(poses, text);
  EXPECT_NE(open().find("00.txt:7: field 8 is not a number: 'x0.5'"), std::string::npos) << open();
  auto few = original;
  few[2] = "1 0 0 0 0 1 0 0 0 0 1";
  write_lines(poses, few);
  EXPECT_NE(open().find("00.txt:3: 11 fields"), std::string::npos) << open();
  write_lines(poses, original);
  EXPECT_EQ(open(), "");

  // A truncated PNG and an unreadable one.
  const fs::path image = root / "sequences" / "00" / "image_2" / "000005.png";
  const auto size = fs::file_size(image);
  fs::resize_file(image, size / 2);
  const KittiSequence s = open_sequence(root.string(), "00", true);
  const std::string truncated = error_of([&] { check_images(s); });
  EXPECT_NE(truncated.find("000005.png: cannot decode"), std::string::npos) << truncated;
  std::ofstream(root / "sequences" / "00" / "image_2" / "000000.png") << "not a png";
  EXPECT_NE(open().find("000000.png: cannot decode"), std::string::npos) << open();

  // A gap in the numbering, and times that do not match.
  fs::remove(root / "sequences" / "01" / "image_2" / "000004.png");
  const std::string gap = error_of([&] { open_sequence(root.string(), "01", true); });
  EXPECT_NE(gap.find("'000005.png' where '000004.png' belongs"), std::string::npos) << gap;
  fs::remove_all(root);
}

TEST(KittiReader, SequenceLists) {
  EXPECT_EQ(parse_sequence_list("00,02, 4"), (std::vector<std::string>{"00", "02", "04"}));
  EXPECT_EQ(parse_sequence_list("11-13"), (std::vector<std::string>{"11", "12", "13"}));
  EXPECT_THROW(parse_sequence_list("0x"), Error);
  EXPECT_THROW(parse_sequence_list(""), Error);
  // Too large a number or range is named, not an overflow or an allocation failure.
  EXPECT_NE(error_of([] { parse_sequence_list("99999999999"); }).find("'99999999999' is not a sequence number (more than six digits)"),
            std::string::npos);
  EXPECT_NE(error_of([] { parse_sequence_list("0-2000000000"); }).find("more than six digits"), std::string::npos);
  EXPECT_NE(error_of([] { parse_sequence_list("0-200000"); }).find("range '0-200000' names more than 10000 sequences"),
            std::string::npos);
  EXPECT_NE(error_of([] { parse_sequence_list("../etc"); }).find("'../etc' is not a sequence number"), std::string::npos);
}

TEST(Windows, StrideTCoversEveryPairOnceAndTheTailToo) {
  const size_t steps = 4;
  const WindowSampler sampler({21, 23, 5}, steps, steps, 1, false);  // 20 pairs, 22 pairs, 4 pairs
  std::map<std::pair<size_t, size_t>, int> covered;  // (sequence, pair) -> times
  for (const auto& w : sampler.epoch_order(0))
    for (size_t t = 0; t < steps; ++t) ++covered[{w.sequence, w.start + t}];
  for (size_t pair = 0; pair < 20; ++pair) EXPECT_EQ((covered[{0, pair}]), 1) << pair;  // 20 = 5 windows of 4
  for (size_t pair = 0; pair < 22; ++pair) EXPECT_GE((covered[{1, pair}]), 1) << pair;  // the tail window overlaps
  for (size_t pair = 0; pair < 4; ++pair) EXPECT_EQ((covered[{2, pair}]), 1) << pair;
  EXPECT_EQ(sampler.windows_per_epoch(), 5u + 6u + 1u);
  // Stride 1: each pair in T windows, fewer at the ends.
  const WindowSampler dense({21}, steps, 1, 1, false);
  EXPECT_EQ(dense.windows_per_epoch(), 17u);
  std::map<size_t, int> dense_cover;
  for (const auto& w : dense.epoch_order(0))
    for (size_t t = 0; t < steps; ++t) ++dense_cover[w.start + t];
  for (size_t pair = 3; pair < 17; ++pair) EXPECT_EQ(dense_cover[pair], 4) << pair;
  // A window longer than a sequence is an error naming it.
  EXPECT_NE(error_of([] { WindowSampler({10, 3}, 4, 4, 1, false); }).find("sequence #1 has 3 frames"), std::string::npos);
  EXPECT_NE(error_of([] { WindowSampler({10, 3}, 4, 4, 1, false, {"00", "07"}); }).find("sequence 07 has 3 frames"),
            std::string::npos);
}

TEST(Windows, ShufflingIsSeededAndDiffersByEpoch) {
  const WindowSampler a({200, 150}, 5, 5, 7, true), b({200, 150}, 5, 5, 7, true), c({200, 150}, 5, 5, 8, true);
  EXPECT_EQ(a.epoch_order(0), b.epoch_order(0));
  EXPECT_EQ(a.epoch_order(3), b.epoch_order(3));
  EXPECT_NE(a.epoch_order(0), a.epoch_order(1));
  EXPECT_NE(a.epoch_order(0), c.epoch_order(0));
  // A shuffle is a permutation of the same windows.
  auto sorted = [](std::vector<WindowRef> v) {
    std::sort(v.begin(), v.end(), [](auto& x, auto& y) { return std::tie(x.sequence, x.start) < std::tie(y.sequence, y.start); });
    return v;
  };
  EXPECT_EQ(sorted(a.epoch_order(2)), WindowSampler({200, 150}, 5, 5, 7, false).epoch_order(0));
}

// The loader tests' inputs: both rendered sequences at 32x16, with their normalisation statistics.
constexpr FrameSize kLoaderSize{32, 16};
std::pair<std::shared_ptr<Split>, NormalizationStats> loader_inputs() {
  auto split = std::make_shared<Split>(open_split(rendered_root().string(), {"00", "01"}, true));
  const NormalizationStats stats = compute_stats(split->sequences, kLoaderSize, 1);
  return {split, stats};
}

TEST(Loader, BatchesCarryFramesAndTargetsAndARestoredPositionContinuesExactly) {
  const auto [split, stats] = loader_inputs();
  const FrameSize size = kLoaderSize;
  LoaderOptions options;
  options.batch = 3;
  options.steps = 3;
  options.stride = 2;
  options.seed = 5;
  options.prefetch = 2;
  WindowLoader loader(split, size, stats, options);
  // Read 1.5 epochs, remembering the position after batch 4.
  std::vector<Batch> straight;
  LoaderPosition saved;
  const size_t total = loader.batches_per_epoch() * 3 / 2 + 1;
  for (size_t i = 0; i < total; ++i) {
    straight.push_back(loader.next());
    if (i == 3) saved = loader.position();
  }
  EXPECT_GE(straight.back().epoch, 1u);
  const Batch& first = straight[0];
  EXPECT_EQ(first.frames.size(), 3u * 4 * 3 * 16 * 32);
  EXPECT_EQ(first.targets.size(), 3u * 3 * 6);
  // Targets are the relative poses of the window's frames.
  const auto& w = first.windows[1];
  const auto& poses = *split->sequences[w.sequence].poses;
  const PoseVector v = pose_to_vector(relative_pose(poses[w.start + 2], poses[w.start + 3]));
  for (size_t k = 0; k < 6; ++k) EXPECT_NEAR(first.targets[(1 * 3 + 2) * 6 + k], v[k], 1e-6);
  // Frames are normalised with the statistics.
  const auto raw = load_frame(split->sequences[w.sequence].images[w.start + 1], size);
  const size_t frame_size = 3 * 16 * 32;
  EXPECT_NEAR(first.frames[(1 * 4 + 1) * frame_size + 100], (raw[100] - stats.mean[0]) / stats.std[0], 1e-5);

  WindowLoader resumed(split, size, stats, options, saved);
  for (size_t i = 4; i < total; ++i) {
    const Batch b = resumed.next();
    EXPECT_EQ(b.windows, straight[i].windows) << "batch " << i;
    EXPECT_EQ(b.frames, straight[i].frames) << "batch " << i;
    EXPECT_EQ(b.epoch, straight[i].epoch);
  }
  // Every window of an epoch is handed out once.
  std::vector<WindowRef> epoch_windows;
  for (const auto& b : straight)
    if (b.epoch == 0) epoch_windows.insert(epoch_windows.end(), b.windows.begin(), b.windows.end());
  EXPECT_EQ(epoch_windows.size(), loader.windows_per_epoch());
  EXPECT_TRUE(straight[loader.batches_per_epoch() - 1].last_in_epoch);
}

// Mirroring: a mirrored window's frames are the plain ones flipped left-right, and its targets are
// the relative pose of the flipped scene, S·T·S with S = diag(-1, 1, 1) computed here with
// matrices, not the loader's sign rule. Which windows are mirrored is the same for a resumed
// loader and for two shards of the batch.
TEST(Loader, MirroredWindowsAreFlippedFramesWithTheMirroredMotion) {
  const auto [split, stats] = loader_inputs();
  const FrameSize size = kLoaderSize;
  LoaderOptions options;
  options.batch = 4;
  options.steps = 3;
  options.stride = 2;
  options.seed = 7;
  options.prefetch = 0;
  LoaderOptions mirrored_options = options;
  mirrored_options.mirror = 0.5;
  const WindowLoader plain(split, size, stats, options), mirrored(split, size, stats, mirrored_options);
  Eigen::Matrix4d flip = Eigen::Matrix4d::Identity();
  flip(0, 0) = -1;
  const size_t frame_size = 3 * 16 * 32;
  size_t flipped = 0, kept = 0;
  for (LoaderPosition at{0, 0}; at.epoch < 2; at = plain.prepare(at).after) {
    const Batch a = plain.prepare(at), b = mirrored.prepare(at);
    ASSERT_EQ(a.windows, b.windows);
    for (size_t w = 0; w < a.window_count; ++w) {
      const bool is_mirrored = window_mirrored(7, at.epoch, at.window + w, 0.5);
      (is_mirrored ? flipped : kept) += 1;
      for (size_t t = 0; t <= 3; ++t)
        for (size_t row = 0; row < 3 * 16; ++row)
          for (size_t x = 0; x < 32; ++x) {
            const size_t base = (w * 4 + t) * frame_size + row * 32;
            ASSERT_EQ(b.frames[base + x], a.frames[base + (is_mirrored ? 31 - x : x)]) << w << " " << t;
          }
      const auto& poses = *split->sequences[a.windows[w].sequence].poses;
      for (size_t t = 0; t < 3; ++t) {
        const Pose relative = relative_pose(poses[a.windows[w].start + t], poses[a.windows[w].start + t + 1]);
        const PoseVector expected = pose_to_vector(is_mirrored ? Pose(flip * relative * flip) : relative);
        for (size_t k = 0; k < 6; ++k) EXPECT_NEAR(b.targets[(w * 3 + t) * 6 + k], expected[k], 1e-6) << w << " " << t << " " << k;
      }
    }
  }
  EXPECT_GT(flipped, 0u);
  EXPECT_GT(kept, 0u);
  // Two shards of the same global batches mirror what one process does.
  LoaderOptions shard0 = mirrored_options, shard1 = mirrored_options;
  shard0.shards = shard1.shards = 2;
  shard1.shard = 1;
  const WindowLoader first_half(split, size, stats, shard0), second_half(split, size, stats, shard1);
  for (LoaderPosition at{0, 0}; at.epoch < 1; at = mirrored.prepare(at).after) {
    const Batch whole = mirrored.prepare(at), h0 = first_half.prepare(at), h1 = second_half.prepare(at);
    std::vector<float> joined = h0.frames;
    joined.insert(joined.end(), h1.frames.begin(), h1.frames.end());
    EXPECT_EQ(joined, whole.frames);
  }
  EXPECT_EQ(mirrored_pose(PoseVector{1, 2, 3, 4, 5, 6}), (PoseVector{-1, 2, 3, 4, -5, -6}));
}

TEST(Loader, ABadImageIsReportedByNext) {
  const fs::path root = damaged_copy("loader");
  std::ofstream(root / "sequences" / "00" / "image_2" / "000007.png") << "broken";
  auto split = std::make_shared<Split>(open_split(root.string(), {"00"}, true));
  LoaderOptions options;
  options.batch = 100;  // the whole sequence in one batch
  options.steps = 2;
  options.stride = 2;
  options.shuffle = false;
  WindowLoader loader(split, {32, 16}, NormalizationStats{}, options);
  const std::string message = error_of([&] { loader.next(); });
  EXPECT_NE(message.find("000007.png: cannot decode"), std::string::npos) << message;
  // Prefetched (by default), the error comes from the loader's thread, which names no use of the
  // data: predict printed "loading training data".
  EXPECT_EQ(message.rfind("loading frames: ", 0), 0u) << message;
  fs::remove_all(root);
}

TEST(Preprocess, StatisticsAreComputedOnceAndCachedBesideTheData) {
  const fs::path root = damaged_copy("stats");
  const Split split = open_split(root.string(), {"00", "01"}, true);
  const FrameSize size{24, 12};
  const std::string cache = stats_cache_path(root.string(), split.sequences, size, 2);
  // The key holds everything the statistics depend on: another sampling or camera is another file.
  EXPECT_NE(cache, stats_cache_path(root.string(), split.sequences, size, 3));
  Split other_camera = split;
  for (auto& s : other_camera.sequences) s.camera = "image_3";
  EXPECT_NE(cache, stats_cache_path(root.string(), other_camera.sequences, size, 2));
  EXPECT_FALSE(fs::exists(cache));
  const NormalizationStats computed = cached_stats(root.string(), split.sequences, size, 2);
  EXPECT_TRUE(fs::exists(cache));
  // By hand over the same frames.
  double sum = 0, squares = 0, count = 0;
  size_t frames = 0;
  for (const auto& s : split.sequences)
    for (size_t i = 0; i < s.frames(); i += 2, ++frames) {
      const auto f = load_frame(s.images[i], size);
      for (size_t p = 0; p < 24 * 12; ++p) sum += f[p], squares += double(f[p]) * f[p], ++count;
    }
  EXPECT_EQ(computed.frames, frames);
  EXPECT_NEAR(computed.mean[0], sum / count, 1e-9);
  EXPECT_NEAR(computed.std[0], std::sqrt(squares / count - (sum / count) * (sum / count)), 1e-9);
  // The second call reads the cache, not the images: a value planted in the file comes back.
  std::ofstream(cache) << R"({"mean": [0.1, 0.123, 0.3], "std": [0.2, 0.2, 0.2], "frames": 99})";
  const NormalizationStats again = cached_stats(root.string(), split.sequences, size, 2);
  EXPECT_EQ(again.mean[1], 0.123);
  EXPECT_EQ(again.frames, 99u);
  fs::remove_all(root);
}

// The pre-flight pass reads every header before training: a truncated PNG, a frame of another size
// or another channel count deep in a sequence is named; a second pass over unchanged files only
// lists them (its fingerprint), and a changed file is looked at again.
// data.resize: crop keeps the largest centred window of the input's aspect ratio. A frame of two
// ramps (red = the source column, green = the source row, both exact in 8 bits) shows where each
// input pixel came from: area interpolation of a linear ramp gives the ramp's value at the
// footprint's centre, so input pixel u' holds source column (u' + 0.5) / scale - 0.5 + x, to the
// 8-bit rounding of the output (0.5). The intrinsics the geometry gives must map a point the same way.
TEST(Preprocess, CropAndStretchMapPixelsAsTheirIntrinsicsSay) {
  const fs::path folder = fs::temp_directory_path() / ("magicvo-resize-" + std::to_string(::getpid()));
  fs::create_directories(folder);
  cv::Mat ramps(150, 200, CV_8UC3);
  for (int y = 0; y < ramps.rows; ++y)
    for (int x = 0; x < ramps.cols; ++x) ramps.at<cv::Vec3b>(y, x) = cv::Vec3b(0, uchar(y), uchar(x));  // BGR
  const std::string path = (folder / "ramps.png").string();
  cv::imwrite(path, ramps);
  const Eigen::Matrix3d k = (Eigen::Matrix3d() << 180, 0, 97.3, 0, 170, 71.8, 0, 0, 1).finished();
  for (const ResizePolicy policy : {ResizePolicy::kCrop, ResizePolicy::kStretch}) {
    const FrameSize size{32, 16, policy};
    const ResizeGeometry g = resize_geometry(200, 150, size);
    if (policy == ResizePolicy::kCrop) {  // 2:1 of 200x150: all 200 columns, rows 25..124
      EXPECT_EQ(g.x, 0);
      EXPECT_EQ(g.y, 25);
      EXPECT_EQ(g.width, 200);
      EXPECT_EQ(g.height, 100);
      EXPECT_DOUBLE_EQ(g.scale_x, g.scale_y);
    } else {
      EXPECT_EQ(g.width, 200);
      EXPECT_EQ(g.height, 150);
      EXPECT_DOUBLE_EQ(g.scale_y, 16.0 / 150);
    }
    const auto frame = load_frame(path, size);
    const size_t area = size.width * size.height;
    const Eigen::Matrix3d after = resized_intrinsics(k, g);
    for (size_t v = 0; v < size.height; ++v)
      for (size_t u = 0; u < size.width; ++u) {
        const double column = (double(u) + 0.5) / g.scale_x - 0.5 + g.x, row = (double(v) + 0.5) / g.scale_y - 0.5 + g.y;
        EXPECT_NEAR(frame[0 * area + v * size.width + u] * 255.0, column, 0.5 + 1e-3) << name_of(policy) << " " << u;
        EXPECT_NEAR(frame[1 * area + v * size.width + u] * 255.0, row, 0.5 + 1e-3) << name_of(policy) << " " << v;
        // The point the source camera sees at (column, row) is where the input's camera puts it.
        const Eigen::Vector3d ray = k.inverse() * Eigen::Vector3d(column, row, 1);
        const Eigen::Vector3d seen = after * ray;
        EXPECT_NEAR(seen.x() / seen.z(), double(u), 1e-9);
        EXPECT_NEAR(seen.y() / seen.z(), double(v), 1e-9);
      }
  }
  // The statistics of a crop are not a stretch's.
  const std::vector<KittiSequence> none;
  EXPECT_NE(stats_cache_path("r", none, {32, 16, ResizePolicy::kCrop}, 5),
            stats_cache_path("r", none, {32, 16, ResizePolicy::kStretch}, 5));
  fs::remove_all(folder);
}

TEST(Preflight, EveryImageHeaderIsCheckedAndTheResultRemembered) {
  const fs::path root = damaged_copy("preflight");
  const Split split = open_split(root.string(), {"00", "01"}, true);
  const ImageHeader header = read_image_header(split.sequences[0].images[5]);
  EXPECT_EQ(header, (ImageHeader{48, 24, 3, 8}));
  EXPECT_EQ(preflight_images(split.sequences, root.string()), 23u + 17u);
  EXPECT_EQ(preflight_images(split.sequences, root.string()), 0u) << "the fingerprint should have matched";
  const fs::path image = root / "sequences" / "01" / "image_2" / "000011.png";
  const std::string bytes = [&] {
    std::ifstream in(image, std::ios::binary);
    return std::string(std::istreambuf_iterator<char>(in), {});
  }();
  // Truncated: the header is intact, the end is missing.
  std::ofstream(image, std::ios::binary) << bytes.substr(0, bytes.size() - 40);
  std::string message = error_of([&] { preflight_images(split.sequences, root.string()); });
  EXPECT_NE(message.find("01/image_2/000011.png: truncated PNG"), std::string::npos) << message;
  // Another size, and a grey frame among colour ones.
  cv::imwrite(image.string(), cv::Mat(24, 50, CV_8UC3, cv::Scalar(1, 2, 3)));
  message = error_of([&] { preflight_images(split.sequences, root.string()); });
  EXPECT_NE(message.find("000011.png: image is 50x24 with 3 channel(s) of 8 bits; the sequence's first"),
            std::string::npos)
      << message;
  cv::imwrite(image.string(), cv::Mat(24, 48, CV_8UC1, cv::Scalar(7)));
  message = error_of([&] { preflight_images(split.sequences, root.string()); });
  EXPECT_NE(message.find("000011.png: image is 48x24 with 1 channel(s)"), std::string::npos) << message;
  std::ofstream(image, std::ios::binary) << "not an image";
  message = error_of([&] { preflight_images(split.sequences, root.string()); });
  EXPECT_NE(message.find("000011.png: cannot decode the image"), std::string::npos) << message;
  fs::remove_all(root);
}

TEST(Synth, RenderingIsDeterministicFromTheSeed) {
  const fs::path a = fs::temp_directory_path() / ("magicvo-synth-a-" + std::to_string(::getpid()));
  const fs::path b = fs::temp_directory_path() / ("magicvo-synth-b-" + std::to_string(::getpid()));
  const auto poses = generate_car_trajectory({4, 9, 10.0});
  render_sequence(a.string(), "00", poses, {40, 20, 9, 1, 2});
  render_sequence(b.string(), "00", poses, {40, 20, 9, 1, 1});  // another thread count, same pixels
  render_sequence(b.string(), "01", poses, {40, 20, 10, 1, 1});
  auto bytes = [](const fs::path& p) {
    std::ifstream file(p, std::ios::binary);
    return std::string(std::istreambuf_iterator<char>(file), {});
  };
  for (int i = 0; i < 4; ++i) {
    const std::string name = fmt::format("{:06d}.png", i);
    EXPECT_EQ(bytes(a / "sequences/00/image_2" / name), bytes(b / "sequences/00/image_2" / name)) << name;
    EXPECT_NE(bytes(a / "sequences/00/image_2" / name), bytes(b / "sequences/01/image_2" / name)) << name;
  }
  EXPECT_EQ(generate_car_trajectory({50, 3, 10.0}), generate_car_trajectory({50, 3, 10.0}));
  fs::remove_all(a);
  fs::remove_all(b);
}

// Bottom-tenth pixels of the sky's colour (bright and blue-tinged: the horizon's (199, 214, 230),
// whiter under clouds) in a rendered frame; asphalt, paint and speckle are grey with blue < red.
size_t sky_pixels_in_bottom_tenth(const fs::path& png) {
  const cv::Mat image = cv::imread(png.string(), cv::IMREAD_COLOR);
  size_t count = 0;
  for (int v = image.rows - image.rows / 10; v < image.rows; ++v)
    for (int u = 0; u < image.cols; ++u) {
      const cv::Vec3b bgr = image.at<cv::Vec3b>(v, u);
      count += bgr[2] >= 185 && bgr[1] >= 200 && bgr[0] >= 220 && bgr[0] > bgr[2];
    }
  return count;
}

// Along the real KITTI trajectories (KITTI 03 climbs 43 m, 09 varies by 38 m) the camera stays at
// KITTI's 1.65 m above the rendered road, and at the demo's size no frame of each sequence's
// steepest 60 frames shows sky where the road should be.
TEST(Synth, TheRoadFollowsEveryKittiTrajectoryUpAndDown) {
  const fs::path folder = fs::path(MAGICVO_SHARED_DIR) / "kitti" / "poses";
  MAGICVO_REQUIRE(fs::exists(folder / "00.txt"), "needs ../shared/kitti/poses (the real KITTI trajectories)");
  const fs::path out = fs::temp_directory_path() / ("magicvo-synth-kitti-" + std::to_string(::getpid()));
  for (int s = 0; s <= 10; ++s) {
    const std::string id = fmt::format("{:02d}", s);
    const auto poses = read_poses_file((folder / (id + ".txt")).string());
    const auto heights = camera_heights_above_road(poses);
    double worst = 0;
    for (double h : heights) worst = std::max(worst, std::abs(h - 1.65));
    EXPECT_LE(worst, 0.2) << "KITTI " << id << ": the camera's height above the road is off by " << worst << " m";
    // The 60 frames where the road rises or falls fastest.
    constexpr size_t kWindow = 60;
    size_t steepest = 0;
    double most = -1;
    for (size_t i = 0; i + kWindow < poses.size(); i += 10) {
      const double rise = std::abs(poses[i + kWindow](1, 3) - poses[i](1, 3));
      if (rise > most) most = rise, steepest = i;
    }
    const std::vector<Pose> window(poses.begin() + steepest, poses.begin() + steepest + kWindow);
    render_sequence(out.string(), id, window, {192, 64, 1, 0, 0});
    size_t frames_with_sky = 0;
    for (size_t i = 0; i < kWindow; ++i)
      frames_with_sky += sky_pixels_in_bottom_tenth(out / "sequences" / id / "image_2" / fmt::format("{:06d}.png", i)) > 0;
    EXPECT_EQ(frames_with_sky, 0u) << "KITTI " << id << ", frames " << steepest << "+" << kWindow << " (the road "
                                   << (poses[steepest + kWindow](1, 3) < poses[steepest](1, 3) ? "climbs " : "falls ")
                                   << most << " m)";
  }
  // A generated (level) trajectory renders on the plane through its start, as before.
  for (double h : camera_heights_above_road(generate_car_trajectory({300, 4, 10.0}))) EXPECT_NEAR(h, 1.65, 0.05);
  fs::remove_all(out);
}

// Buildings, poles and parked cars stand on the road each frame sees, along every real KITTI
// trajectory. KITTI's ground truth drifts in height (09 comes back to its start 3.2 m off it, where its loop
// closes), so boxes placed once at the height of the road beside them floated metres above it,
// or sank under it, when seen from frames after the drift.
TEST(Synth, ObjectsStandOnTheRoadEveryFrameSees) {
  constexpr double kFootingTolerance = 1e-6;  // metres: rounding only
  const fs::path folder = fs::path(MAGICVO_SHARED_DIR) / "kitti" / "poses";
  MAGICVO_REQUIRE(fs::exists(folder / "00.txt"), "needs ../shared/kitti/poses (the real KITTI trajectories)");
  for (int s = 0; s <= 10; ++s) {
    const std::string id = fmt::format("{:02d}", s);
    const auto gaps = object_footing_gaps(read_poses_file((folder / (id + ".txt")).string()), s + 101, 10, 60.0);
    const auto worst = std::max_element(gaps.begin(), gaps.end());
    std::printf("KITTI %s: the farthest an object stands off the road: %.3g m\n", id.c_str(), *worst);
    EXPECT_LE(*worst, kFootingTolerance) << "KITTI " << id << ", frame " << 10 * (worst - gaps.begin());
  }
  for (double gap : object_footing_gaps(generate_car_trajectory({600, 3, 10.0}), 3, 10, 60.0))
    EXPECT_LE(gap, kFootingTolerance);
}

// Where a trajectory drives a street twice (KITTI 00, 05, 06, 07 and 09 close loops), the second
// pass's buildings, poles and cars do not stand inside the first's.
TEST(Synth, NoObjectStandsInsideThoseOfAnotherPass) {
  const fs::path folder = fs::path(MAGICVO_SHARED_DIR) / "kitti" / "poses";
  MAGICVO_REQUIRE(fs::exists(folder / "07.txt"), "needs ../shared/kitti/poses (the real KITTI trajectories)");
  for (const char* id : {"05", "07"})
    EXPECT_EQ(objects_inside_other_passes(read_poses_file((folder / (std::string(id) + ".txt")).string()),
                                          std::stoi(id) + 101),
              0u)
        << "KITTI " << id;
}

TEST(Config, DataSectionReadsAndChecks) {
  const Config config = parse_config("data:\n  root: /tmp/k\n  steps: 5\n  train: \"00 01\"\n", "d.yaml");
  EXPECT_EQ(config.data.root, "/tmp/k");
  EXPECT_EQ(config.data.steps, 5u);
  EXPECT_EQ(parse_sequence_list(config.data.train), (std::vector<std::string>{"00", "01"}));
  EXPECT_NE(error_of([&] { parse_config("data:\n  steps: 0\n", "d.yaml"); }).find("data.steps"),
            std::string::npos);
}

}  // namespace
}  // namespace magicvo
