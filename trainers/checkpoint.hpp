#pragma once
// Training checkpoints in HDF5, format 2:
//   /format_version                      int
//   /model/<name>                        the model's named state (parameters and buffers), with shapes
//   /model/input_mean, /input_std,       the model's constants (MagicVO::constants), in double: the
//          /pose_mean, /pose_std         input normalisation and the head's output standardisation
//   /optimizer/type, /optimizer/steps    and /optimizer/state/<parameter name>/<state name>
//   /rng/seed, /rng/offset               the dropout stream (RandomStream)
//   /loader/epoch, /loader/window        the data loader's position
//   /train/epoch, /train/step, /train/best_score
//   /normalization/frames                how many training frames the input statistics came from
//   /motion/mean, /motion/std            the training split's relative motion (6 each: the mean-motion
//                                        baseline of eval; absent in checkpoints written before it)
//   /config                              the configuration's text
// Written atomically: a temporary file in the same folder, flushed, fsync'ed and renamed over the
// target; the previous checkpoint is kept beside it as <name>.prev.h5. Loading checks the version,
// every name and shape, and says exactly what does not match. Format 1 (until 0.4.0) kept the
// constants beside the model, as /normalization/mean, /std, /pose_mean and /pose_std (the last two
// absent in its first files: 0 and 1); it still loads.
#include <array>
#include <limits>
#include <optional>
#include <string>
#include <vector>

#include "core/philox.hpp"
#include "datasets/preprocess.hpp"
#include "model/magicvo.hpp"
#include "optim/optimizer.hpp"

namespace magicvo {

inline constexpr int64_t kCheckpointVersion = 2;

struct TrainingState {
  uint64_t epoch = 0;  // epochs completed
  uint64_t step = 0;   // optimizer steps taken
  uint64_t loader_epoch = 0, loader_window = 0;
  RandomStream rng;
  double best_score = std::numeric_limits<double>::infinity();
  uint64_t stats_frames = 0;
  // The model's constants as the file holds them (MagicVO::constants), checked: finite, and every
  // deviation positive. Read once here; load_checkpoint gives them to the model.
  std::vector<ModelConstant> model_constants;
  // The training split's relative motion, as PoseVector (tx, ty, tz, rx, ry, rz).
  std::optional<PoseVector> motion_mean, motion_std;
  std::string config_text;
};

template <typename T>
void save_checkpoint(const std::string& path, MagicVO<T>& model, Optimizer<T>* optimizer, const TrainingState& state);

// Loads parameters (and the optimizer's state when `optimizer` is given) into existing objects.
template <typename T>
TrainingState load_checkpoint(const std::string& path, MagicVO<T>& model, Optimizer<T>* optimizer);

// The state and configuration alone, to build the model a checkpoint holds.
TrainingState read_checkpoint_state(const std::string& path);

// The input normalisation among a model's constants, as the loaders take it (frames: the training state's).
NormalizationStats input_normalization(const std::vector<ModelConstant>& constants, uint64_t frames = 0);

}  // namespace magicvo
