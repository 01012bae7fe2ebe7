// Rendering a sequence (render_sequence): rays cast into the street through KITTI's P2, frames
// written in parallel, then times, calibration and poses in the KITTI layout.
#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>

#include <atomic>
#include <cmath>
#include <filesystem>
#include <mutex>
#include <thread>

#include "core/error.hpp"
#include "datasets/kitti.hpp"
#include "datasets/synth.hpp"
#include "datasets/synth/street.hpp"
#include "io/output_file.hpp"

namespace magicvo {

namespace fs = std::filesystem;
using namespace synth;

namespace {

void write_text(const fs::path& path, const std::string& text) { write_file(path.string(), text, "dataset file"); }

}  // namespace

Eigen::Matrix<double, 3, 4> kitti_projection(int width, int height) {
  // KITTI 00's P2 at 1241x376: fx = fy = 718.856, cx = 607.1928, cy = 185.2157, baseline term 45.38608.
  const double sx = width / 1241.0, sy = height / 376.0;
  Eigen::Matrix<double, 3, 4> p = Eigen::Matrix<double, 3, 4>::Zero();
  p(0, 0) = 718.856 * sx;
  p(1, 1) = 718.856 * sy;
  p(0, 2) = 607.1928 * sx;
  p(1, 2) = 185.2157 * sy;
  p(2, 2) = 1;
  p(0, 3) = 45.38608 * sx;
  p(1, 3) = -0.1130887 * sy;
  p(2, 3) = 0.003779761;
  return p;
}

namespace {

// Frame `index` of a sequence, seen from `pose` through `projection`, with ss x ss rays a pixel.
cv::Mat render_frame(const Street& street, const Pose& pose, size_t index, int width, int height,
                     const Eigen::Matrix<double, 3, 4>& projection, int ss) {
  const double fx = projection(0, 0), fy = projection(1, 1), cx = projection(0, 2), cy = projection(1, 2);
  const Eigen::Matrix3d r = pose.topLeftCorner<3, 3>();
  const Eigen::Vector3d origin = pose.topRightCorner<3, 1>();
  // Bin the nearby boxes into screen tiles by their projected bounds, so each ray tests only
  // the few boxes that can cover its pixel.
  const auto nearby = street.boxes_near(index, origin, 160.0);
  constexpr int kTile = 16;
  const int tiles_x = (width + kTile - 1) / kTile, tiles_y = (height + kTile - 1) / kTile;
  std::vector<std::vector<const Box*>> tiles(size_t(tiles_x) * tiles_y);
  for (const Box& box : nearby) {
    double u0 = INFINITY, u1 = -INFINITY, v0 = INFINITY, v1 = -INFINITY;
    int in_front = 0;
    bool straddles = false;
    for (const auto& corner : Street::corners(box)) {
      const Eigen::Vector3d c = r.transpose() * (corner - origin);
      if (c.z() < 0.05) {
        straddles = true;
        continue;
      }
      ++in_front;
      u0 = std::min(u0, fx * c.x() / c.z() + cx);
      u1 = std::max(u1, fx * c.x() / c.z() + cx);
      v0 = std::min(v0, fy * c.y() / c.z() + cy);
      v1 = std::max(v1, fy * c.y() / c.z() + cy);
    }
    if (in_front == 0) continue;  // wholly behind the camera
    if (straddles) u0 = v0 = -INFINITY, u1 = v1 = INFINITY;  // partly behind: anywhere on screen
    const int tx0 = std::max(0, int(std::floor(u0 - 1)) / kTile), tx1 = std::min(tiles_x - 1, int(std::min(u1 + 1, 1e6)) / kTile);
    const int ty0 = std::max(0, int(std::floor(v0 - 1)) / kTile), ty1 = std::min(tiles_y - 1, int(std::min(v1 + 1, 1e6)) / kTile);
    if (u1 < 0 || v1 < 0 || u0 > width || v0 > height) continue;
    for (int ty = ty0; ty <= ty1; ++ty)
      for (int tx = tx0; tx <= tx1; ++tx) tiles[size_t(ty) * tiles_x + tx].push_back(&box);
  }
  cv::Mat image(height, width, CV_8UC3);
  for (int v = 0; v < height; ++v)
    for (int u = 0; u < width; ++u) {
      const auto& candidates = tiles[size_t(v / kTile) * tiles_x + u / kTile];
      Eigen::Vector3d sum(0, 0, 0);
      for (int a = 0; a < ss; ++a)
        for (int b = 0; b < ss; ++b) {
          const double pu = u + (a + 0.5) / ss, pv = v + (b + 0.5) / ss;
          const Eigen::Vector3d direction = (r * Eigen::Vector3d((pu - cx) / fx, (pv - cy) / fy, 1.0)).normalized();
          sum += street.trace(index, origin, direction, candidates);
        }
      sum /= double(ss * ss);
      auto to_byte = [](double c) { return cv::saturate_cast<uint8_t>(std::lround(clamp(c, 0, 1) * 255)); };
      image.at<cv::Vec3b>(v, u) = cv::Vec3b(to_byte(sum.z()), to_byte(sum.y()), to_byte(sum.x()));  // BGR
    }
  return image;
}

// Beside the images, what a KITTI sequence has: times.txt, calib.txt and the poses.
void write_sequence_files(const fs::path& sequence, const std::string& root, const std::string& id,
                          const std::vector<Pose>& poses, const Eigen::Matrix<double, 3, 4>& projection) {
  std::string times;
  for (size_t i = 0; i < poses.size(); ++i) times += fmt::format("{:.6e}\n", i * 0.1);
  write_text(sequence / "times.txt", times);
  std::string calib;
  for (int camera = 0; camera < 4; ++camera) {
    Eigen::Matrix<double, 3, 4> p = projection;
    if (camera < 2) p.col(3).setZero();  // the grey cameras: cam0 is the reference
    calib += fmt::format("P{}:", camera);
    for (int k = 0; k < 12; ++k) calib += fmt::format(" {:.12e}", p(k / 4, k % 4));
    calib += "\n";
  }
  calib += "Tr: 1 0 0 0 0 1 0 0 0 0 1 0\n";
  write_text(sequence / "calib.txt", calib);
  write_poses_file((fs::path(root) / "poses" / (id + ".txt")).string(), poses);
}

}  // namespace

void render_sequence(const std::string& root, const std::string& id, const std::vector<Pose>& poses,
                     const RenderOptions& options) {
  if (options.width < 8 || options.height < 8) fail_as<DataError>("render: image size {}x{} is too small", options.width, options.height);
  if (options.supersample < 0 || options.supersample > 4) fail_as<DataError>("render: supersample must be 0 (auto) or 1..4");
  check_sequence_id(id);  // it names folders inside `root`: never a path out of it
  const fs::path sequence = fs::path(root) / "sequences" / id;
  const fs::path images = sequence / "image_2";
  make_folders(images.string(), "sequence " + id + "'s image folder");
  for (const auto& entry : fs::directory_iterator(images))
    if (entry.path().extension() == ".png") fs::remove(entry.path());

  const Street street(poses, options.seed);
  const auto projection = kitti_projection(options.width, options.height);
  // Anti-aliasing where it is cheap; at KITTI's full size one ray per pixel keeps 1,000 frames
  // under a minute on two cores.
  const int ss = options.supersample ? options.supersample : (options.width * options.height <= 640 * 192 ? 2 : 1);

  std::atomic<size_t> next{0};
  std::atomic<bool> failed{false};
  std::string failure;
  std::mutex failure_mutex;
  auto worker = [&] {
    for (size_t i; (i = next++) < poses.size() && !failed;) {
      try {
        const cv::Mat image = render_frame(street, poses[i], i, options.width, options.height, projection, ss);
        const std::string path = (images / fmt::format("{:06d}.png", i)).string();
        write_image(path, image, "frame", false);  // a render can be made again: no fsync per frame
      } catch (const std::exception& error) {
        std::lock_guard<std::mutex> lock(failure_mutex);
        failure = error.what();
        failed = true;
      }
    }
  };
  const unsigned count = options.threads ? options.threads : std::max(1u, std::thread::hardware_concurrency());
  std::vector<std::thread> threads;
  for (unsigned t = 0; t < count; ++t) threads.emplace_back(worker);
  for (auto& thread : threads) thread.join();
  if (failed) fail_as<DataError>("rendering sequence {}: {}", id, failure);

  write_sequence_files(sequence, root, id, poses, projection);
}

std::vector<double> camera_heights_above_road(const std::vector<Pose>& poses) {
  const Ground ground(poses);
  std::vector<double> heights;
  for (size_t i = 0; i < poses.size(); ++i)
    heights.push_back(ground.intersect(i, poses[i].topRightCorner<3, 1>(), Eigen::Vector3d(0, 1, 0), INFINITY));
  return heights;
}

}  // namespace magicvo
