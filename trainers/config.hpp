#pragma once
// The run configuration, read from a YAML file (configs/*.yaml) with yaml-cpp. Sections: model,
// data, train, loss, optimizer, clip, gemm, distributed. Every key is optional (the defaults are the paper's); an
// unknown section or key, a key given twice, a value of the wrong type, not exact or out of range
// is an error naming the file, line and key, so a typo never passes silently. Files written for
// the earlier OpenCV reader (a first line `%YAML:1.0`, lists as text) read the same.
#include <string>
#include <utility>
#include <vector>

#include "datasets/layouts.hpp"
#include "datasets/preprocess.hpp"
#include "model/magicvo.hpp"
#include "runtime/context.hpp"
#include "trainers/training_step.hpp"
#include "optim/optimizer.hpp"

namespace magicvo {

// Where the data is and how it is cut into windows (datasets/).
struct DataConfig {
  std::string root = "data/kitti";  // a KITTI-layout folder; relative paths are taken from the working directory
  std::string camera = "image_2";
  std::string train = "00 02 04 06 08 10";  // the paper's split
  std::string validate = "03 05 07 09";
  std::string test = "11-21";
  size_t steps = 6;          // T: frame pairs per window (T+1 frames)
  size_t stride = 6;         // frames between window starts (T: every pair once per epoch)
  size_t batch = 1;          // windows per step
  bool shuffle = true;       // seeded by model.seed and the epoch
  size_t prefetch = 4;       // batches prepared ahead on a background thread
  bool cache_frames = false; // keep preprocessed frames in memory (small inputs, small datasets)
  size_t stats_every = 5;    // normalisation statistics from every n-th training frame
  double mirror = 0;         // share of training windows flipped left-right, their motion mirrored (0: none)
  ResizePolicy resize = ResizePolicy::kStretch;  // how a frame becomes the model's input (datasets/preprocess.hpp)
  DataLayout layout = DataLayout::kAuto;  // each sequence's layout (datasets/layouts.hpp); auto: found from its folder
  double max_time_difference = 0.02;      // TUM and EuRoC: the most a frame's and its pose's times may differ, s
};

// How `data`'s sequences are read.
inline SequenceSource sequence_source(const DataConfig& data) {
  return {data.layout, data.camera, data.max_time_difference};
}

// The arithmetic a training run computes in. Float is the product; double makes rounding ~1e-9 of
// float's, so that tests of logic (N ranks against one process, a resume on another number of
// ranks) are decided by the logic and not by the order of a sum (docs: every layer has a double
// build, checked against finite differences). A double run writes double checkpoints; eval,
// predict and the API load them into the float model.
enum class Precision { kFloat, kDouble };
inline constexpr EnumNames<Precision, 2> kPrecisionNames{{{Precision::kFloat, "float"}, {Precision::kDouble, "double"}}};
constexpr const auto& enum_names(Precision) { return kPrecisionNames; }

// The training run (trainers/trainer).
struct TrainConfig {
  size_t epochs = 10;
  size_t max_steps = 0;             // stop after this many steps of this invocation; a resume counts from its checkpoint (0: no limit)
  double time_budget_minutes = 0;   // stop, with a checkpoint, once this much time has passed (0: no limit)
  size_t checkpoint_every = 500;    // steps between writes of last.h5 (also at each epoch end)
  bool validate = true;             // a validation pass at each epoch end
  size_t inference_window = 0;      // pairs per forward pass when predicting whole sequences (0: data.steps)
  size_t inference_batch = 0;       // windows per forward pass when predicting whole sequences (0: data.batch)
  std::string pretrained;           // FlowNetS weights (HDF5, conv1.0.weight ...) for the encoder
  bool freeze_encoder = false;      // keep the encoder's weights fixed
  Precision precision = Precision::kFloat;  // train.precision: float | double
};

// Data-parallel training over MPI (lib/dist, trainers/trainer): how the ranks exchange gradients
// and watch each other. Nothing here changes what a run computes.
struct DistributedConfig {
  double bucket_mb = 25;        // gradients per exchange, as PyTorch DDP's bucket_cap_mb
  bool overlap = true;          // exchange a bucket while backward computes the layers below it
  size_t check_every = 100;     // steps between comparisons of the ranks' parameters (0: never)
  double timeout_seconds = 300; // a rank silent this long is named and the job stopped
  // Devices of the ranks on one machine, one per local rank ("0:0,0:1" or parts of names);
  // --device or $MAGICVO_DEVICE take precedence. Empty: the local rank's GPU.
  std::string devices;
};

struct Config {
  GemmBackend gemm_backend = GemmBackend::kAuto;  // gemm.backend: auto | clblast | host (lib/blas/gemm.hpp)
  ModelConfig model;
  DataConfig data;
  TrainConfig train;
  uint64_t seed = 1;  // model.seed: parameter initialisation (and, later, shuffling and dropout)
  LossConfig loss;
  OptimizerConfig optimizer;
  ClipConfig clip;
  DistributedConfig distributed;
  std::string source;  // the file's path, for messages
  std::string text;    // the file's text, stored with checkpoints
};

Config load_config(const std::string& path);

// The model's input: its size and how frames are brought to it.
inline FrameSize frame_size(const Config& c) { return {c.model.input_width, c.model.input_height, c.data.resize}; }

// Windows per forward pass when predicting whole sequences (validation, eval, predict, the API).
inline size_t inference_batch(const Config& c) { return c.train.inference_batch ? c.train.inference_batch : c.data.batch; }
// Pairs per forward pass when none is asked for: train.inference_window, else data.steps.
inline size_t inference_window(const Config& c) { return c.train.inference_window ? c.train.inference_window : c.data.steps; }

// Every key of a configuration with its value as text ("model.lstm_hidden" -> "1000"), in the
// order of the sections above: to compare two runs' configurations.
std::vector<std::pair<std::string, std::string>> config_values(const Config& config);
// The same with how each value is written: `text` for names, paths and sequence lists, else a
// number or true/false (the Python package's dict).
struct ConfigItem {
  std::string key, value;
  bool text = false;
};
std::vector<ConfigItem> config_items(const Config& config);

// The configuration as YAML with every key written out (overrides from the command line applied):
// what a checkpoint stores, so that a resumed run, eval and predict see the run exactly as it was.
std::string config_to_yaml(const Config& config);

// One key whose value differs between a checkpoint's configuration and the current one.
struct ConfigChange {
  std::string key, before, after;
  bool allowed;  // it changes how long, how often or from where, not which run (resumable_keys)
};
// Keys a resumed run may change without becoming a different run: length and budget, how often it
// saves and validates, the learning rate, where the data is and how it is loaded (the key table in
// config.cpp says which).
std::vector<std::string> resumable_keys();
std::vector<ConfigChange> config_changes(const Config& before, const Config& after);
// Parses YAML text; `source` names it in messages.
Config parse_config(const std::string& text, const std::string& source);

}  // namespace magicvo
