#pragma once
// Running a trained model over whole sequences: predicted relative poses composed into a
// trajectory, the KITTI errors against the ground truth, and two baselines beside it so a user
// sees what the network adds: zero motion, and the training split's mean motion per frame.
#include <string>
#include <vector>

#include <memory>
#include <optional>

#include "trainers/config.hpp"
#include "datasets/loader.hpp"
#include "dist/communicator.hpp"
#include "datasets/tum.hpp"
#include "metrics/kitti_metrics.hpp"
#include "model/magicvo.hpp"

namespace magicvo {

struct SequencePrediction {
  std::string id;
  std::vector<PoseVector> relatives;  // one per frame pair
  std::vector<Pose> poses;            // one per frame, starting at the ground truth's first pose (or identity)
};

// Predicts every pair of a sequence, `window` pairs per forward pass (windows back to back, the
// last one aligned to the sequence's end; a pair in two windows keeps the first prediction), or
// the whole sequence in one pass when `window` is 0. `batch` windows go through together.
// T: the model's arithmetic (float; double in a train.precision: double run's validation).
template <typename T>
SequencePrediction predict_sequence(MagicVO<T>& model, const KittiSequence& sequence, const FrameSize& size,
                                    const NormalizationStats& stats, size_t window, size_t batch);

// The device memory, in elements of T, that a first evaluation pass of `batch` windows of `steps`
// pairs allocates: the frames uploaded for it and the model's forward (MagicVO::planned_elements).
template <typename T>
size_t planned_prediction_elements(const MagicVO<T>& model, size_t batch, size_t steps);

// The shapes of predict_sequence's passes over `sequences` (`window`, `batch` as it takes them):
// full batches, and a sequence's last, smaller one.
struct PassShape {
  size_t windows = 0, steps = 0;
  bool operator==(const PassShape& other) const { return windows == other.windows && steps == other.steps; }
};
std::vector<PassShape> prediction_pass_shapes(const std::vector<KittiSequence>& sequences, size_t window, size_t batch);

// Before eval or predict runs: the largest of those passes' plans must fit the device beside what
// the model holds, else fails naming `what`, the pass and both figures. (Going from one shape to
// the next holds one tensor twice for a moment; that is checked as it is made.)
template <typename T>
void check_prediction_memory(MagicVO<T>& model, const std::vector<KittiSequence>& sequences, size_t window,
                             size_t batch, const std::string& what);

// The mean and standard deviation (population) of each component of the relative poses of the
// split's consecutive frames: the "mean motion" baseline, and the head's output standardisation.
struct MotionStatistics {
  PoseVector mean, std;
};
MotionStatistics motion_statistics(const Split& split);
inline PoseVector mean_motion(const Split& split) { return motion_statistics(split).mean; }

struct SequenceEvaluation {
  std::string id;
  SequencePrediction prediction;
  std::vector<Pose> ground_truth;
  OdometryErrors model, zero_motion, mean_motion;
  double loss = 0;  // the pose loss of eq. 5 over the sequence's pairs
};

struct Evaluation {
  std::vector<SequenceEvaluation> sequences;
  OdometryErrors model, zero_motion, mean_motion;  // over all sequences together (combine: the devkit's)
  struct {
    OdometryErrors model, zero_motion, mean_motion;
  } of_sequences;                                  // each sequence weighing the same (mean_of_sequences)
  Alignment alignment = Alignment::kNone;          // of every trajectory before it was scored
  double loss = 0;                                 // mean over all pairs
  size_t window = 0;
  std::string architecture = "MagicVO";  // architecture_name of the model, for the table and plots
};

// A trajectory's x-z plot (equal axes, start marked), as eval draws it but without ground truth.
void write_trajectory_plot(const std::string& path, const std::vector<Pose>& poses, const std::string& title);

// The model a checkpoint holds, on a device, with its configuration and input statistics: what
// eval, predict and the public API run.
struct LoadedModel {
  Config config;
  NormalizationStats stats;
  std::optional<PoseVector> motion_mean;  // the training split's, when the checkpoint has it
  std::unique_ptr<Context> context;
  std::unique_ptr<MagicVO<float>> model;
  size_t default_window() const {
    return inference_window(config);
  }
};
LoadedModel load_trained_model(const std::string& checkpoint, const std::string& device);
// What predict runs on a loaded model: `window` pairs per forward pass (-1: its default_window();
// 0: the whole sequence at once), its inference batch, the largest pass's memory checked first.
// The trajectory starts at the sequence's first ground-truth pose, else the identity.
SequencePrediction predict_with(LoadedModel& loaded, const KittiSequence& sequence, int window);

// With a distributed `world`, rank r predicts sequences r, r + N, ... and the predictions are
// gathered: every rank returns the same evaluation. The model and both baselines are scored after
// `alignment` (the trajectories written are the model's as predicted).
template <typename T>
Evaluation evaluate_split(MagicVO<T>& model, const Split& split, const FrameSize& size,
                          const NormalizationStats& stats, size_t window, size_t batch, const PoseVector& mean,
                          double rotation_weight, Communicator* world = nullptr,
                          Alignment alignment = Alignment::kNone);

// The paper's Table 2 layout: per sequence t_rel (%) and r_rel (deg/100 m), then both means, for
// the model and the two baselines.
std::string format_table(const Evaluation& evaluation);
std::string evaluation_json(const Evaluation& evaluation);

// Several checkpoints' evaluations of the same sequences (the runs of several seeds, `names` their
// folders): per sequence and for both means, the model's t_rel, r_rel and ATE as mean ± sample
// standard deviation (n - 1) over the checkpoints where defined, and each checkpoint's figure.
std::string format_summary(const std::vector<std::string>& names, const std::vector<Evaluation>& evaluations);
std::string summary_json(const std::vector<std::string>& names, const std::vector<std::string>& checkpoints,
                         const std::vector<Evaluation>& evaluations);
// XX.txt (the prediction, in `format`), XX_trajectory.png (x-z, ground truth against prediction),
// XX_errors.png (error against segment length) per sequence, and results.json, into `folder`; in
// TUM's format also the ground truth, XX_gt.txt, with the times of the split's times.txt.
void write_evaluation(const Evaluation& evaluation, const Split& split, const std::string& folder,
                      PoseFormat format = PoseFormat::kKitti);

}  // namespace magicvo
