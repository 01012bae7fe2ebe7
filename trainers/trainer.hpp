#pragma once
// The training loop behind `magicvo train`: epochs over the training split with the configured
// dropout, clipping and optimizer; a progress line and a CSV log of every step (and of every
// validation); a validation pass each epoch with the KITTI errors; last.h5 every N steps and at
// each epoch end, best.h5 on the best validation t_rel; a loss-curve PNG; exact resume from a
// checkpoint; SIGINT/SIGTERM finish the step, write a checkpoint and exit 0; a loss or gradient
// that turns NaN or infinite stops the run naming the step and the tensor, the last good
// checkpoint left intact.
#include <cstdint>
#include <functional>
#include <optional>
#include <string>

namespace magicvo {

// What a step leaves for a caller that watches the run (TrainOptions::on_step).
struct StepReport {
  uint64_t step = 0;   // optimizer steps taken, this one included
  uint64_t epoch = 0;  // the epoch the step was in, from 1
  double loss = 0, grad_norm = 0, learning_rate = 0;  // as train_log.csv has them
};

struct TrainOptions {
  std::string config;
  std::string resume;      // a checkpoint to continue from
  std::string device;      // see choose_device
  std::string out = "runs/train";
  std::string data;        // overrides data.root
  std::string pretrained;  // overrides train.pretrained
  bool freeze_encoder = false;
  size_t max_steps = 0;    // overrides train.max_steps when non-zero
  std::optional<uint64_t> seed;  // overrides model.seed (train --seeds)
  bool quiet = false;      // no progress line
  bool overwrite = false;  // a new run may replace the run in `out` (trainers/run_folder.hpp)
  // Resuming with a configuration that differs from the checkpoint's in a key outside
  // resumable_keys() (the model, the data's shape and split, the seed, the optimizer) is refused
  // unless this is set; every difference is printed either way.
  bool allow_config_change = false;
  // The configuration's text, read in place of the file: `config` then only names it in messages
  // (the Python package's dict configurations).
  std::string config_text;
  // Told after every step; returning false stops the run as a signal does: the step's checkpoint
  // is written, and run_training returns with `interrupted` (and `stopped_by_caller`) set. For a
  // run of one process (the Python package's on_step).
  std::function<bool(const StepReport&)> on_step;
};

struct TrainResult {
  bool interrupted = false;  // stopped by a signal, a step limit or the time budget
  bool signalled = false;    // by a signal (SIGINT, SIGTERM) to any rank
  bool stopped_by_caller = false;  // by TrainOptions::on_step
  std::string last_checkpoint, best_checkpoint;
  uint64_t steps = 0, epochs = 0;
  double best_score = 0;
  double seconds = 0;
};

class Communicator;
// The device of this rank: the local rank's entry of a comma-separated list (--device, else
// $MAGICVO_DEVICE, else `configured`: distributed.devices), else the local rank's GPU among those
// of the machine, else the first device. In a world of one: the list's first entry (rank 0's), else the default.
std::string device_of_rank(const Communicator& world, const std::string& option, const std::string& configured = "");

// Throws Error for bad input and for non-finite values (after saying which step and tensor).
TrainResult run_training(const TrainOptions& options);

}  // namespace magicvo
