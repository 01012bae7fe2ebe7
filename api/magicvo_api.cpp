// The public API (include/magicvo/magicvo.hpp) over the library: each call is the one that the
// `magicvo` command makes for the same job, so the two give the same results; errors of any layer
// come out as api::Error.
#define MAGICVO_BUILDING_API 1
#include "magicvo/magicvo.hpp"

#include <utility>

#include "blas/gemm.hpp"
#include "trainers/config.hpp"
#include "core/error.hpp"
#include "datasets/kitti.hpp"
#include "datasets/preflight.hpp"
#include "geometry/pose_geometry.hpp"
#include "metrics/kitti_metrics.hpp"
#include "runtime/device.hpp"
#include "runtime/opencl.hpp"
#include "trainers/evaluation.hpp"
#include "trainers/open_model.hpp"
#include "trainers/trainer.hpp"

namespace magicvo::api {

namespace {

// Runs `work`, turning the library's exceptions into the one the API declares.
template <typename Work>
auto guarded(Work&& work) -> decltype(work()) {
  try {
    return work();
  } catch (const api::Error&) {
    throw;
  } catch (const cl::Error& error) {
    throw api::Error("OpenCL: " + describe(error));
  } catch (const std::exception& error) {
    throw api::Error(error.what());
  }
}

PoseMatrix to_matrix(const Pose& pose) {
  PoseMatrix m{};
  for (int r = 0; r < 3; ++r)
    for (int c = 0; c < 4; ++c) m[size_t(r * 4 + c)] = pose(r, c);
  return m;
}

Pose to_pose(const PoseMatrix& m) {
  Pose pose = Pose::Identity();
  for (int r = 0; r < 3; ++r)
    for (int c = 0; c < 4; ++c) pose(r, c) = m[size_t(r * 4 + c)];
  return pose;
}

std::vector<Pose> to_poses(const std::vector<PoseMatrix>& matrices) {
  std::vector<Pose> poses;
  poses.reserve(matrices.size());
  for (const auto& m : matrices) poses.push_back(to_pose(m));
  return poses;
}

}  // namespace

std::string version() { return MAGICVO_VERSION; }

std::vector<Device> list_devices() {
  return guarded([] {
    std::vector<Device> out;
    for (const auto& entry : enumerate_devices())
      out.push_back({entry.index_label(), entry.name, entry.vendor, entry.platform_name, entry.is_gpu,
                     entry.global_memory_bytes});
    return out;
  });
}

struct Predictor::Impl {
  LoadedModel loaded;
};

Predictor::Predictor(std::unique_ptr<Impl> impl) : impl_(std::move(impl)) {}
Predictor::~Predictor() = default;
Predictor::Predictor(Predictor&&) noexcept = default;
Predictor& Predictor::operator=(Predictor&&) noexcept = default;

Predictor Predictor::load(const std::string& checkpoint, const std::string& device) {
  return guarded([&] {
    auto impl = std::make_unique<Impl>();
    impl->loaded = load_trained_model(checkpoint, device);
    return Predictor(std::move(impl));
  });
}

Predictor Predictor::from_config(const std::string& config, const std::string& device) {
  return guarded([&] {
    auto impl = std::make_unique<Impl>();
    LoadedModel& loaded = impl->loaded;
    loaded.config = load_config(config);
    OpenModel<float> opened = open_model<float>(device, loaded.config, GemmChoice::kConfigured);
    loaded.context = std::move(opened.context), loaded.model = std::move(opened.model);
    loaded.model->set_input_normalization(loaded.stats.mean, loaded.stats.std);  // an untrained model's defaults
    return Predictor(std::move(impl));
  });
}

std::string Predictor::device_name() const { return impl_->loaded.context->info().name; }
int Predictor::input_width() const { return int(impl_->loaded.config.model.input_width); }
int Predictor::input_height() const { return int(impl_->loaded.config.model.input_height); }
size_t Predictor::default_window() const { return impl_->loaded.default_window(); }

namespace {
// What `magicvo predict` computes for frames without ground truth: relative poses, and the
// trajectory composed from the identity.
SequencePrediction predict_frames(LoadedModel& loaded, const std::vector<std::string>& images, int window) {
  if (images.size() < 2) fail("predict: {} frame(s); a sequence needs at least two", images.size());
  if (window < -1) fail("predict: window {}: give -1 (the checkpoint's default), 0 (the whole sequence) or pairs", window);
  check_frames_match(images);
  KittiSequence sequence;
  sequence.id = "frames";
  sequence.images = images;
  return predict_with(loaded, sequence, window);
}
}  // namespace

std::vector<RelativePose> Predictor::predict(const std::vector<std::string>& images, int window) {
  return guarded([&] {
    const SequencePrediction prediction = predict_frames(impl_->loaded, images, window);
    return std::vector<RelativePose>(prediction.relatives.begin(), prediction.relatives.end());
  });
}

std::vector<PoseMatrix> Predictor::trajectory(const std::vector<std::string>& images, int window) {
  return guarded([&] {
    std::vector<PoseMatrix> out;
    for (const Pose& pose : predict_frames(impl_->loaded, images, window).poses) out.push_back(to_matrix(pose));
    return out;
  });
}

TrainingResult train(const TrainingRun& run) {
  return guarded([&] {
    TrainOptions options;
    options.config = run.config;
    options.data = run.data;
    options.out = run.out;
    options.resume = run.resume;
    options.device = run.device;
    options.max_steps = run.max_steps;
    options.quiet = run.quiet;
    const TrainResult result = run_training(options);
    return TrainingResult{result.interrupted, result.last_checkpoint, result.best_checkpoint,
                          result.steps,       result.epochs,          result.seconds};
  });
}

OdometryScore score(const std::vector<PoseMatrix>& ground_truth, const std::vector<PoseMatrix>& estimate) {
  return guarded([&] {
    const OdometryErrors errors = evaluate_odometry(to_poses(ground_truth), to_poses(estimate));
    return OdometryScore{errors.t_rel_percent, errors.r_rel_deg_per_100m, errors.segments, errors.ate_m};
  });
}

std::vector<PoseMatrix> read_poses(const std::string& path) {
  return guarded([&] {
    std::vector<PoseMatrix> out;
    for (const Pose& pose : read_poses_file(path)) out.push_back(to_matrix(pose));
    return out;
  });
}

void write_poses(const std::string& path, const std::vector<PoseMatrix>& poses) {
  guarded([&] { write_poses_file(path, to_poses(poses)); });
}

}  // namespace magicvo::api
