#pragma once
// MagicVO-CL's public API: what a program needs to use MagicVO on an OpenCL device. It lists the
// devices, loads a trained checkpoint and predicts the relative poses and the trajectory of a
// sequence of frames, trains with a configuration, and scores a trajectory with the KITTI metrics.
// Only this header is installed. The library's kernels are embedded in it, so nothing else has
// to be found at run time. Errors are thrown as magicvo::api::Error, whose message names the
// file, key or device concerned.
#include <array>
#include <cstdint>
#include <memory>
#include <stdexcept>
#include <string>
#include <vector>

#if defined(MAGICVO_BUILDING_API)
#define MAGICVO_API __attribute__((visibility("default")))
#else
#define MAGICVO_API
#endif

namespace magicvo::api {

class MAGICVO_API Error : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

// The library's version, "0.4.0" (CHANGELOG.md).
MAGICVO_API std::string version();

struct Device {
  std::string id;  // "P:D": platform and device index, as `magicvo devices` prints them
  std::string name, vendor, platform;
  bool is_gpu = false;
  uint64_t memory_bytes = 0;
};
MAGICVO_API std::vector<Device> list_devices();

// One frame pair's motion: translation in metres (x, y, z), then Euler angles in radians, as the
// KITTI poses of the training data define them.
using RelativePose = std::array<double, 6>;
// A camera pose as a KITTI poses file holds it: the first three rows of the 4 x 4 matrix.
using PoseMatrix = std::array<double, 12>;

// A trained model on a device.
class MAGICVO_API Predictor {
 public:
  // A checkpoint written by `magicvo train` (best.h5 or last.h5) on `device`: "P:D", part of its
  // name, or empty (the first GPU, else the first device).
  static Predictor load(const std::string& checkpoint, const std::string& device = "");
  // An untrained model of a configuration (configs/*.yaml), its parameters initialised from
  // model.seed as training starts them, with the default normalisation: to check a configuration's
  // shapes, memory and speed on a device before training it.
  static Predictor from_config(const std::string& config, const std::string& device = "");
  ~Predictor();
  Predictor(Predictor&&) noexcept;
  Predictor& operator=(Predictor&&) noexcept;

  std::string device_name() const;
  int input_width() const;   // frames are resized to this, as in training
  int input_height() const;
  // Pairs per forward pass when `window` is negative: the checkpoint's train.inference_window,
  // else its data.steps (what `magicvo predict` uses).
  size_t default_window() const;

  // The motion between consecutive frames of image files in order (any format OpenCV reads),
  // `window` pairs per forward pass (0: all at once). A monocular model's scale is the scale of
  // the data it was trained on.
  std::vector<RelativePose> predict(const std::vector<std::string>& images, int window = -1);
  // The same, composed into the camera's trajectory from the identity: one pose per frame.
  std::vector<PoseMatrix> trajectory(const std::vector<std::string>& images, int window = -1);

 private:
  struct Impl;
  explicit Predictor(std::unique_ptr<Impl> impl);
  std::unique_ptr<Impl> impl_;
};

// `magicvo train`'s options: a configuration (configs/*.yaml) and where its data and output go.
struct TrainingRun {
  std::string config;
  std::string data;           // overrides data.root when given
  std::string out = "runs/train";
  std::string resume;         // a checkpoint to continue from
  std::string device;
  size_t max_steps = 0;       // 0: the configuration's limit
  bool quiet = true;          // no progress line
};
struct TrainingResult {
  bool interrupted = false;   // stopped by a signal, a step limit or the time budget
  std::string last_checkpoint, best_checkpoint;
  uint64_t steps = 0, epochs = 0;
  double seconds = 0;
};
MAGICVO_API TrainingResult train(const TrainingRun& run);

// The KITTI odometry metrics, as the devkit computes them (segments of 100 to 800 m).
struct OdometryScore {
  double t_rel_percent = 0;       // mean translation error, %
  double r_rel_deg_per_100m = 0;  // mean rotation error, degrees per 100 m
  size_t segments = 0;            // 0: the trajectory is shorter than 100 m
  double ate_m = 0;               // RMSE of the positions, unaligned
};
MAGICVO_API OdometryScore score(const std::vector<PoseMatrix>& ground_truth, const std::vector<PoseMatrix>& estimate);

// KITTI poses files: one pose per line, 12 numbers.
MAGICVO_API std::vector<PoseMatrix> read_poses(const std::string& path);
MAGICVO_API void write_poses(const std::string& path, const std::vector<PoseMatrix>& poses);

}  // namespace magicvo::api
