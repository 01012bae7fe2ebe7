#include "trainers/trainer.hpp"

#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <csignal>
#include <filesystem>
#include <fstream>
#include <optional>
#include <set>
#include <sstream>
#include <type_traits>

#include "blas/gemm.hpp"
#include "trainers/config.hpp"
#include "datasets/preflight.hpp"
#include "core/error.hpp"
#include "io/output_file.hpp"
#include "dist/communicator.hpp"
#include "dist/gradient_exchange.hpp"
#include "trainers/checkpoint.hpp"
#include "io/state_io.hpp"
#include "geometry/pose_geometry.hpp"
#include "optim/grad_clip.hpp"
#include "trainers/evaluation.hpp"
#include "trainers/open_model.hpp"
#include "trainers/run_folder.hpp"
#include "trainers/run_logs.hpp"

namespace magicvo {

namespace fs = std::filesystem;

namespace {

std::atomic<int> stop_signal{0};
extern "C" void request_stop(int signal) { stop_signal = signal; }

// Installs SIGINT/SIGTERM handlers for the run's lifetime: the current step finishes first.
class StopOnSignal {
 public:
  StopOnSignal() {
    stop_signal = 0;
    previous_int_ = std::signal(SIGINT, request_stop);
    previous_term_ = std::signal(SIGTERM, request_stop);
  }
  ~StopOnSignal() {
    std::signal(SIGINT, previous_int_);
    std::signal(SIGTERM, previous_term_);
  }

 private:
  void (*previous_int_)(int);
  void (*previous_term_)(int);
};

// FlowNetPytorch's names sit at the top level of a converted file (scripts/convert_flownet.py);
// decoder keys are ignored. A file of a whole model (scripts/import_torch.py: the Bi-LSTM's and the
// head's parameters too) starts the whole model from it, for fine-tuning a model trained elsewhere.
template <typename T>
void load_pretrained(MagicVO<T>& model, const std::string& path, bool say) {
  const Hdf5File file(path, Hdf5File::Mode::kRead);
  if (file.exists("/format_version") && file.exists("/model"))
    fail("--pretrained {}: a training checkpoint (it has /format_version and /model): continue its run with --resume "
         "{}; --pretrained takes weights by name, as scripts/convert_flownet.py and import_torch.py write them",
         path, path);
  load_state(file, "", model.encoder().state(), /*strict=*/false);
  const bool whole = file.exists("/" + model.lstm().parameters().front()->name) ||
                     file.exists("/" + model.head().parameters().front()->name);
  if (whole) {
    load_state(file, "", model.lstm().state(), /*strict=*/false);
    load_state(file, "", model.head().state(), /*strict=*/false);
  }
  // What the file holds beside the model's tensors (FlowNetS's decoder) is said, not dropped unsaid.
  std::set<std::string> used;
  for (const auto& s : model.state()) used.insert(s.name);
  std::vector<std::string> unused;
  for (const auto& name : file.list("/"))
    if (!used.count(name)) unused.push_back(name);
  if (say) {
    fmt::print("{}: {} loaded\n", path, whole ? "every parameter (the encoder, the Bi-LSTM, the head)" : "the encoder");
    if (!unused.empty())
      fmt::print("{}: {} dataset(s) not in the model, not loaded: {}{}\n", path, unused.size(),
                 fmt::join(unused.begin(), unused.begin() + std::min<size_t>(unused.size(), 6), ", "),
                 unused.size() > 6 ? ", ..." : "");
  }
}

// A resumed run is the same run: its configuration is compared with the checkpoint's, key by key.
void compare_with_checkpoint(const Config& config, const TrainingState& state, const TrainOptions& o) {
  const Config stored = parse_config(state.config_text, o.resume + " (its /config)");
  const auto changes = config_changes(stored, config);
  if (changes.empty()) return;
  std::string refused, allowed;
  for (const auto& c : changes)
    (c.allowed ? allowed : refused) += fmt::format("\n  {}: {} -> {}", c.key, c.before.empty() ? "\"\"" : c.before,
                                                   c.after.empty() ? "\"\"" : c.after);
  if (!refused.empty() && !o.allow_config_change)
    fail("--resume {}: the configuration differs from the checkpoint's in keys that make it another run:{}\n"
         "(resume with the checkpoint's values, start a new run, or pass --allow-config-change to take "
         "responsibility){}",
         o.resume, refused, allowed.empty() ? "" : "\nallowed changes:" + allowed);
  const bool new_curve = config.optimizer.schedule == LearningRateSchedule::kCosine && stored.train.epochs != config.train.epochs;
  fmt::print("resuming {} with a changed configuration:{}{}{}\n", o.resume, allowed,
             refused.empty() ? "" : "\naccepted by --allow-config-change:" + refused,
             new_curve ? "\n(the cosine schedule now spans the new number of epochs: its curve changes from here)" : "");
}

// The root's statistics on every rank (read from the root's cache file or computed, they must be
// the same bits everywhere).
NormalizationStats shared_stats(Communicator& world, NormalizationStats stats) {
  const auto all = world.gather_all(&stats, world.is_root() ? sizeof stats : 0, "sharing the normalisation");
  if (all[0].size() != sizeof stats) fail("sharing the normalisation: rank 0 sent {} bytes", all[0].size());
  std::memcpy(&stats, all[0].data(), sizeof stats);
  return stats;
}

// The parameters' sums of squares on every rank, compared bit for bit with rank 0's: the ranks
// apply the same updates to the same values, so any difference is a fault (a device computing
// wrongly, memory corrupted), and the run stops naming it.
template <typename T>
void check_ranks_agree(Communicator& world, MagicVO<T>& model, uint64_t step) {
  const ParameterList<T> parameters = model.parameters();
  std::vector<const Tensor<T>*> values;
  for (auto* p : parameters) values.push_back(&p->value);
  const std::vector<double> sums = sums_of_squares(values);
  const auto all = world.gather_all(sums.data(), sums.size() * sizeof(double), "comparing the ranks' parameters");
  auto sum_of = [&](size_t rank, size_t i) {
    double value = NAN;
    if (all[rank].size() == sums.size() * sizeof(double)) std::memcpy(&value, all[rank].data() + i * sizeof(double), sizeof value);
    return value;
  };
  for (size_t r = 1; r < all.size(); ++r)
    for (size_t i = 0; i < parameters.size(); ++i)
      if (all[r].size() != all[0].size() ||
          std::memcmp(all[r].data() + i * sizeof(double), all[0].data() + i * sizeof(double), sizeof(double)) != 0)
        fail("step {}: rank {}'s parameters differ from rank 0's ({}: sum of squares {} against {}); the ranks have "
             "diverged, stopping",
             step, r, parameters[i]->name, sum_of(r, i), sum_of(0, i));
}

std::string format_duration(double seconds) {
  if (!std::isfinite(seconds) || seconds < 0) return "?";
  const long s = long(seconds);
  return s >= 3600 ? fmt::format("{}h{:02d}m", s / 3600, (s / 60) % 60) : fmt::format("{}m{:02d}s", s / 60, s % 60);
}

}  // namespace

// The device of this rank: see trainer.hpp.
std::string device_of_rank(const Communicator& world, const std::string& option, const std::string& configured) {
  std::string spec = device_spec_from(option);
  if (spec.empty()) spec = configured;  // one process too: it runs where rank 0 would (and refuses what it would)
  std::vector<std::string> listed;
  std::stringstream items(spec);
  for (std::string item; std::getline(items, item, ',');)
    if (!item.empty()) listed.push_back(item);
  if (!listed.empty()) return listed[world.distributed() ? size_t(world.local_rank()) % listed.size() : 0];
  if (!world.distributed()) return spec;
  const std::vector<DeviceEntry> devices = enumerate_devices();
  std::vector<std::string> gpus;
  for (const auto& entry : devices)
    if (entry.is_gpu) gpus.push_back(entry.index_label());
  return gpus.empty() ? devices.at(0).index_label() : gpus[size_t(world.local_rank()) % gpus.size()];
}

namespace {

// One run of `magicvo train`. The constructor sets it up in a fixed order that every rank follows
// (the collective calls among them); run() is the loop: a step, its log row, the epoch's end
// (validation and checkpoints), a periodic checkpoint, the ranks' agreement, and whether to stop.
// T: the arithmetic of the model, its gradients and optimizer state (train.precision).
template <typename T>
class Trainer {
 public:
  Trainer(const TrainOptions& options, Config config);
  TrainResult run();

 private:
  void open_data();
  void build_model();
  void start_or_resume_state();
  void check_memory_plan();
  void announce() const;
  StepResult step(const Batch& batch);
  void log_step(const Batch& batch, const StepResult& step, double step_seconds);
  void end_epoch(const Batch& batch);
  void validate();
  void save(const std::string& path);
  std::string stop_reason();  // empty: go on
  TrainResult finish();
  double elapsed() const {
    return std::chrono::duration<double>(std::chrono::steady_clock::now() - start_time_).count();
  }

  const TrainOptions& options_;
  Communicator& world_;
  const bool root_;  // the one rank that writes checkpoints, logs and plots, and prints
  const std::chrono::steady_clock::time_point start_time_ = std::chrono::steady_clock::now();
  Config config_;
  TrainingState state_;
  std::shared_ptr<Split> train_split_, validation_split_;
  MotionStatistics motion_;  // the head's output standardisation and the mean-motion baseline
  FrameSize size_;
  NormalizationStats stats_;
  std::unique_ptr<Context> context_;
  std::unique_ptr<MagicVO<T>> model_;
  StepBuffers<T> step_buffers_;  // training_step's, kept across steps
  ParameterList<T> trained_;
  std::unique_ptr<WindowLoader> loader_;
  std::unique_ptr<Optimizer<T>> optimizer_;
  std::unique_ptr<GradientExchange<T>> exchange_;
  std::unique_ptr<RunLogs> logs_;
  TrainResult result_;
  bool terminal_ = false;  // a progress line redrawn in place
  double recent_rate_ = 0;
  uint64_t first_step_ = 0;
  uint64_t memory_held_ = 0, memory_step_ = 0, memory_validation_ = 0;  // the memory plan's figures, in bytes
};

template <typename T>
Trainer<T>::Trainer(const TrainOptions& options, Config config)
    : options_(options), world_(Communicator::world()), root_(world_.is_root()), config_(std::move(config)) {
  // A resumed run must be the same run: settled before any data is read.
  if (!options_.resume.empty()) {
    state_ = read_checkpoint_state(options_.resume);
    compare_with_checkpoint(config_, state_, options_);
  }
  open_data();
  build_model();
  start_or_resume_state();
  result_.last_checkpoint = (fs::path(options_.out) / "last.h5").string();
  result_.best_checkpoint = (fs::path(options_.out) / "best.h5").string();
  const RunLogs::Position resumed_at{state_.step, state_.epoch};
  logs_ = std::make_unique<RunLogs>(options_.out, root_, options_.resume.empty() ? nullptr : &resumed_at);
  terminal_ = root_ && !options_.quiet && ::isatty(STDERR_FILENO);
}


// Every sequence and image header is checked before step 1 (a fingerprint beside the data makes the
// second run quick). The root goes first, so that the other ranks find its fingerprint and statistics cache.
template <typename T>
void Trainer<T>::open_data() {
  const DataConfig& d = config_.data;
  train_split_ = std::make_shared<Split>(open_split(d.root, parse_sequence_list(d.train), true, sequence_source(d)));
  motion_ = motion_statistics(*train_split_);
  if (config_.train.validate)
    validation_split_ = std::make_shared<Split>(open_split(d.root, parse_sequence_list(d.validate), true, sequence_source(d)));
  size_ = frame_size(config_);
  auto check_data = [&] {
    preflight_images(train_split_->sequences, d.root);
    if (validation_split_) preflight_images(validation_split_->sequences, d.root);
    if (!options_.resume.empty())  // the model's own, as it trained with them
      stats_ = input_normalization(state_.model_constants, state_.stats_frames);
    else if (root_)
      stats_ = cached_stats(d.root, train_split_->sequences, size_, d.stats_every);
  };
  if (root_) check_data();
  // The root's turn may take long (every image's header, the statistics): a day's deadline.
  if (world_.distributed()) world_.barrier("checking the data", std::max(world_.timeout(), 86400.0));
  if (!root_) check_data();
  if (world_.distributed() && options_.resume.empty()) stats_ = shared_stats(world_, stats_);
}

// The device, the model (pretrained or frozen parts), the loader, the optimizer and, with several
// ranks, the gradient exchange: each rank's gradients of its share, summed in a fixed order.
template <typename T>
void Trainer<T>::build_model() {
  const DataConfig& d = config_.data;
  const TrainConfig& tc = config_.train;
  OpenModel<T> opened = open_model<T>(device_of_rank(world_, options_.device, config_.distributed.devices), config_,
                                      GemmChoice::kConfigured);
  context_ = std::move(opened.context), model_ = std::move(opened.model);
  if (!tc.pretrained.empty() && options_.resume.empty()) load_pretrained(*model_, tc.pretrained, root_);
  trained_ = model_->parameters();
  if (tc.freeze_encoder) {  // every parameter but the encoder's, in the model's order
    model_->set_encoder_frozen(true);
    const ParameterList<T> frozen = model_->encoder().parameters();
    trained_.erase(std::remove_if(trained_.begin(), trained_.end(),
                                  [&](auto* p) { return std::find(frozen.begin(), frozen.end(), p) != frozen.end(); }),
                   trained_.end());
  }
  LoaderOptions loader_options;
  loader_options.batch = d.batch, loader_options.steps = d.steps, loader_options.stride = d.stride;
  loader_options.seed = config_.seed, loader_options.shuffle = d.shuffle, loader_options.mirror = d.mirror;
  loader_options.prefetch = d.prefetch, loader_options.cache_frames = d.cache_frames;
  loader_options.shard = world_.rank(), loader_options.shards = world_.size();
  loader_ = std::make_unique<WindowLoader>(train_split_, size_, stats_, loader_options,
                                           LoaderPosition{state_.loader_epoch, state_.loader_window});
  // A schedule spans the configured epochs (not --max-steps), so a resumed run follows the same curve.
  config_.optimizer.schedule_steps = tc.epochs * loader_->batches_per_epoch();
  optimizer_ = make_optimizer<T>(config_.optimizer, trained_);
  if (world_.distributed()) {
    if (d.batch < size_t(world_.size()))
      fmt::print(stderr, "warning: data.batch = {} is smaller than the {} ranks: some ranks compute nothing\n", d.batch,
                 world_.size());
    exchange_ = std::make_unique<GradientExchange<T>>(
        world_, trained_, ExchangeOptions{size_t(config_.distributed.bucket_mb * 1048576.0), config_.distributed.overlap});
  }
  check_memory_plan();
}

// The run's memory plan. The parameters, their gradients and the optimizer's state are allocated
// by now (each checked before it was); what the first step allocates, and the largest validation
// pass after it, are summed before any of it is allocated, and a run that would not fit is refused
// with both figures before step 1 (PoCL had aborted mid-step on an input of 2048x4096). A pass at
// another shape than the step's is counted whole, an upper bound: its tensors replace the step's of
// the same layers, each freed after its successor is made.
template <typename T>
void Trainer<T>::check_memory_plan() {
  const DataConfig& d = config_.data;
  const size_t windows = batch_share(d.batch, world_.rank(), world_.size()).count;
  memory_held_ = context_->allocated_bytes();
  memory_step_ = windows ? planned_step_elements(*model_, windows, d.steps) * sizeof(T) : 0;
  memory_validation_ = 0;
  std::string validation;
  if (validation_split_) {  // validate()'s passes, as predict_sequence makes them
    const size_t window = config_.train.inference_window ? config_.train.inference_window : d.steps;
    const ModelConfig& m = config_.model;
    for (const PassShape& shape : prediction_pass_shapes(validation_split_->sequences, window, inference_batch(config_))) {
      // At the step's shape a pass reuses the step's buffers and uploads only its frames.
      const size_t elements = shape.windows == windows && shape.steps == d.steps
                                  ? shape.windows * (shape.steps + 1) * m.frame_channels * m.input_height * m.input_width
                                  : planned_prediction_elements(*model_, shape.windows, shape.steps);
      if (elements * sizeof(T) > memory_validation_) {
        memory_validation_ = elements * sizeof(T);
        validation = fmt::format(" and a validation pass of {} windows of T={}", shape.windows, shape.steps);
      }
    }
  }
  context_->check_allocation(
      memory_step_ + memory_validation_,
      fmt::format("the run's memory plan: a training step of {} windows of T={}{} at {}x{} (activations, gradients "
                  "and workspaces), beside the {:.1f} MiB of parameters, gradients and optimizer state,",
                  windows, d.steps, validation, size_.width, size_.height, double(memory_held_) / (1 << 20)));
}

// A resumed run takes its weights, optimizer state and random stream from the checkpoint; a new
// one standardises the head's output by the training split's motion.
template <typename T>
void Trainer<T>::start_or_resume_state() {
  if (!options_.resume.empty()) {
    load_checkpoint(options_.resume, *model_, optimizer_.get());  // with the model's constants
  } else {
    if (config_.model.standardize_pose) {
      PoseVector scale = motion_.std;
      for (auto& s : scale) s = s > 0 ? s : 1.0;  // a constant component keeps its scale
      model_->head().set_output_standardization(motion_.mean, scale);
    }
    state_.rng = RandomStream{config_.seed, 0};
    model_->set_input_normalization(stats_.mean, stats_.std);
    state_.stats_frames = stats_.frames;
  }
  state_.config_text = config_to_yaml(config_);  // every key, with the command line's overrides
  state_.motion_mean = motion_.mean, state_.motion_std = motion_.std;  // so eval needs no training data
}

template <typename T>
void Trainer<T>::announce() const {
  if (world_.distributed())
    fmt::print("rank {} of {} (local {}): {}\n", world_.rank(), world_.size(), world_.local_rank(), context_->info().name);
  const DataConfig& d = config_.data;
  if (root_)
    fmt::print("training {} ({} parameters) on {}{}: {} windows of T={} in {} sequences, {} steps per epoch, epochs "
               "{}..{}\n",
               options_.config, model_->parameter_count(), context_->info().name,
               world_.distributed()
                   ? fmt::format(" and {} more ranks (batch {} split over {}, gradients summed in {} buckets{})",
                                 world_.size() - 1, d.batch, world_.size(), exchange_->bucket_count(),
                                 config_.distributed.overlap ? " during backward" : " after backward")
                   : std::string(),
               loader_->windows_per_epoch(), d.steps, train_split_->sequences.size(), loader_->batches_per_epoch(),
               state_.epoch + 1, config_.train.epochs);
  const uint64_t device_bytes = context_->info().global_memory_bytes;
  if (root_)
    fmt::print("device memory: {:.1f} MiB planned of {:.1f} MiB (parameters, gradients and optimizer state {:.1f}; a "
               "training step {:.1f}; validation {:.1f})\n",
               double(memory_held_ + memory_step_ + memory_validation_) / (1 << 20), double(device_bytes) / (1 << 20),
               double(memory_held_) / (1 << 20), double(memory_step_) / (1 << 20),
               double(memory_validation_) / (1 << 20));
  if (state_.epoch >= config_.train.epochs && root_)
    fmt::print("nothing to train: {} has completed {} of train.epochs = {}\n", options_.resume, state_.epoch,
               config_.train.epochs);
  std::fflush(stdout);
}

// One optimizer step on the batch; a non-finite loss or gradient stops the run before any update.
template <typename T>
StepResult Trainer<T>::step(const Batch& batch) {
  const size_t steps = config_.data.steps;
  // A rank whose share of this batch is empty (a last batch smaller than the ranks) adds zeros.
  const Shape frame_shape{batch.window_count, steps + 1, kFrameChannels, size_.height, size_.width};
  auto on_device = [&](const Shape& shape, const std::vector<float>& values) {
    if (!batch.window_count) return Tensor<T>();
    if constexpr (std::is_same_v<T, float>) return Tensor<T>::from_host(*context_, shape, values);
    else return Tensor<T>::from_host(*context_, shape, std::vector<T>(values.begin(), values.end()));
  };
  const Tensor<T> frames = on_device(frame_shape, batch.frames);
  const Tensor<T> targets = on_device({batch.window_count, steps, kPoseSize}, batch.targets);
  RandomStream stream = state_.rng;
  const BatchPlace place = exchange_ ? BatchPlace{batch.first_in_batch, batch.global_batch} : BatchPlace{};
  const StepResult result = training_step(*model_, step_buffers_, *optimizer_, frames, targets, stream, config_.loss,
                                          config_.clip, exchange_.get(), place);
  if (!result.non_finite.empty())
    fail("step {}: {} is not finite (tensor: {}); the update was not applied; stopping, {} is the last good checkpoint",
         state_.step + 1, result.non_finite == "loss" ? fmt::format("the loss ({})", result.loss) : "a gradient",
         result.non_finite,
         fs::exists(result_.last_checkpoint) ? result_.last_checkpoint : std::string("(none written yet)"));
  state_.rng = stream;
  ++state_.step;
  return result;
}

// The step's log row and the progress line (redrawn on a terminal, every 50 steps in a log file).
template <typename T>
void Trainer<T>::log_step(const Batch& batch, const StepResult& step, double step_seconds) {
  const DataConfig& d = config_.data;
  const size_t per_epoch = loader_->batches_per_epoch(), epochs = config_.train.epochs;
  const double rate = double(batch.global_batch * d.steps) / step_seconds;
  recent_rate_ = recent_rate_ == 0 ? rate : 0.9 * recent_rate_ + 0.1 * rate;
  logs_->add(StepRow{state_.step, batch.epoch + 1, step.loss, step.grad_norm, rate, elapsed(),
                     scheduled_learning_rate(config_.optimizer, state_.step)});
  const size_t in_epoch = batch.last_in_epoch ? per_epoch : size_t(batch.after.window / d.batch);
  const double steps_left = double(per_epoch - in_epoch) + double(epochs - batch.epoch - 1) * per_epoch;
  const std::string progress =
      fmt::format("epoch {}/{} step {}/{} loss {:.4f} | {:.1f} pairs/s | left {}", batch.epoch + 1, epochs, in_epoch,
                  per_epoch, step.loss, recent_rate_, format_duration(steps_left * d.batch * d.steps / recent_rate_));
  if (terminal_) {
    fmt::print(stderr, "\r{:<100}", progress);
  } else if (!options_.quiet && root_ && (state_.step % 50 == 0 || batch.last_in_epoch)) {
    fmt::print("{}\n", progress);
    std::fflush(stdout);  // lines reach a log file as they happen
  }
}

// The epoch's end: validation (best.h5 on a new best score), last.h5 and the loss curve.
template <typename T>
void Trainer<T>::end_epoch(const Batch& batch) {
  state_.epoch = batch.epoch + 1;
  if (terminal_) fmt::print(stderr, "\n");
  if (validation_split_) validate();
  save(result_.last_checkpoint);
  logs_->draw_loss_curve((fs::path(options_.out) / "loss.png").string());
}

template <typename T>
void Trainer<T>::validate() {
  const TrainConfig& tc = config_.train;
  const size_t window = tc.inference_window ? tc.inference_window : config_.data.steps;
  const Evaluation e = evaluate_split(*model_, *validation_split_, size_, stats_, window, inference_batch(config_),
                                      motion_.mean, config_.loss.rotation_weight, &world_);
  logs_->add(ValidationRow{state_.epoch, state_.step, e.loss, e.model.t_rel_percent, e.model.r_rel_deg_per_100m,
                           e.model.ate_m});
  // The KITTI t_rel when the sequences are long enough for 100 m segments, else the loss.
  const double score = e.model.segments > 0 ? e.model.t_rel_percent : e.loss;
  const std::string kitti = e.model.segments > 0
                                ? fmt::format("t_rel {:.2f} %, r_rel {:.2f} deg/100 m ({} segments)",
                                              e.model.t_rel_percent, e.model.r_rel_deg_per_100m, e.model.segments)
                                : std::string("t_rel n/a (sequences shorter than 100 m)");
  if (root_)
    fmt::print("epoch {} validation: loss {:.4f}, {}{}\n", state_.epoch, e.loss, kitti,
               score < state_.best_score ? " - best so far" : "");
  std::fflush(stdout);
  if (score < state_.best_score) {
    state_.best_score = score;
    save(result_.best_checkpoint);
  }
}

// Only the root writes, and never a checkpoint that could not be resumed from: every weight must be finite.
template <typename T>
void Trainer<T>::save(const std::string& path) {
  if (!root_) return;
  const ParameterList<T> parameters = model_->parameters();
  std::vector<const Tensor<T>*> values;
  for (auto* p : parameters) values.push_back(&p->value);
  const std::vector<double> sums = sums_of_squares(values);
  for (size_t i = 0; i < parameters.size(); ++i)
    if (!std::isfinite(sums[i]))
      fail("step {}: parameter {} is not finite (tensor: {}); stopping without overwriting {}", state_.step,
           parameters[i]->name, parameters[i]->name, path);
  state_.loader_epoch = loader_->position().epoch;
  state_.loader_window = loader_->position().window;
  save_checkpoint(path, *model_, optimizer_.get(), state_);
}

// A signal, the step limit or the time budget. Every rank decides on the root's clock, and stops
// after the same step when any rank got a signal.
template <typename T>
std::string Trainer<T>::stop_reason() {
  const TrainConfig& tc = config_.train;
  const bool step_limit = tc.max_steps && state_.step - first_step_ >= tc.max_steps;
  bool out_of_time = tc.time_budget_minutes > 0 && elapsed() > 60 * tc.time_budget_minutes;
  int signal_seen = stop_signal, signal_rank = world_.rank();
  if (world_.distributed()) {
    const int mine[2] = {stop_signal, out_of_time ? 1 : 0};
    const auto all = world_.gather_all(mine, sizeof mine, "agreeing whether to stop");
    out_of_time = reinterpret_cast<const int*>(all[0].data())[1] != 0;
    signal_seen = 0;
    for (size_t r = 0; r < all.size() && !signal_seen; ++r)
      if (const int s = reinterpret_cast<const int*>(all[r].data())[0]) signal_seen = s, signal_rank = int(r);
  }
  result_.signalled = signal_seen != 0;
  if (result_.stopped_by_caller) return "the caller (on_step returned false)";
  if (signal_seen)
    return fmt::format("signal {}{}", signal_seen, world_.distributed() ? fmt::format(" to rank {}", signal_rank) : "");
  if (step_limit) return fmt::format("the step limit ({} steps)", tc.max_steps);
  if (out_of_time) return fmt::format("the time budget ({} min)", tc.time_budget_minutes);
  return "";
}

template <typename T>
TrainResult Trainer<T>::run() {
  announce();
  StopOnSignal signals;
  first_step_ = state_.step;
  while (state_.epoch < config_.train.epochs) {
    const auto step_start = std::chrono::steady_clock::now();
    const Batch batch = loader_->next();
    const StepResult result = step(batch);
    log_step(batch, result, std::chrono::duration<double>(std::chrono::steady_clock::now() - step_start).count());
    if (options_.on_step &&
        !options_.on_step({state_.step, batch.epoch + 1, result.loss, result.grad_norm,
                           scheduled_learning_rate(config_.optimizer, state_.step)}))
      result_.stopped_by_caller = true;
    const bool epoch_ends = batch.last_in_epoch, periodic = state_.step % config_.train.checkpoint_every == 0;
    if (epoch_ends)
      end_epoch(batch);
    else if (periodic)
      save(result_.last_checkpoint);
    const size_t check_every = config_.distributed.check_every;
    if (world_.distributed() && check_every && state_.step % check_every == 0)
      check_ranks_agree(world_, *model_, state_.step);
    if (const std::string why = stop_reason(); !why.empty()) {
      if (!epoch_ends && !periodic) save(result_.last_checkpoint);
      logs_->draw_loss_curve((fs::path(options_.out) / "loss.png").string());
      if (terminal_) fmt::print(stderr, "\n");
      if (root_)
        fmt::print("stopped by {} after step {}: checkpoint written to {} (resume with --resume {})\n", why,
                   state_.step, result_.last_checkpoint, result_.last_checkpoint);
      result_.interrupted = true;
      break;
    }
  }
  return finish();
}

template <typename T>
TrainResult Trainer<T>::finish() {
  result_.steps = state_.step;
  result_.epochs = state_.epoch;
  result_.best_score = state_.best_score;
  result_.seconds = elapsed();
  if (!result_.interrupted && state_.step > first_step_ && root_)
    fmt::print("finished {} epochs, {} steps in {}: {} (best: {})\n", state_.epoch, state_.step,
               format_duration(result_.seconds), result_.last_checkpoint,
               fs::exists(result_.best_checkpoint) ? result_.best_checkpoint : "-");
  return result_;
}

// The file, then the command line's overrides.
Config read_configuration(const TrainOptions& o, Communicator& world) {
  if (!o.resume.empty() && !o.pretrained.empty())
    fail("--pretrained {} with --resume {}: a resumed run's weights, the encoder's included, come from its "
         "checkpoint; --pretrained starts a new run",
         o.pretrained, o.resume);
  if (o.on_step && world.distributed())
    fail("train: a step callback (on_step) is for a run of one process; this one has {} ranks", world.size());
  Config config = o.config_text.empty() ? load_config(o.config) : parse_config(o.config_text, o.config);
  world.set_timeout(config.distributed.timeout_seconds);
  if (!o.data.empty()) config.data.root = o.data;
  if (!o.pretrained.empty()) config.train.pretrained = o.pretrained;
  if (o.freeze_encoder) config.train.freeze_encoder = true;
  if (o.max_steps) config.train.max_steps = o.max_steps;
  if (o.seed) config.seed = *o.seed;
  return config;
}

}  // namespace

TrainResult run_training(const TrainOptions& options) {
  Communicator& world = Communicator::world();
  Config config = read_configuration(options, world);
  // Nothing is computed before the root owns the output folder, for the whole run.
  std::optional<RunFolder> folder;
  if (world.is_root())
    folder.emplace(options.out,
                   options.resume.empty() ? std::nullopt
                                          : std::optional<uint64_t>(read_checkpoint_state(options.resume).step),
                   options.resume, options.overwrite);
  if (config.train.precision == Precision::kDouble) return Trainer<double>(options, std::move(config)).run();
  return Trainer<float>(options, std::move(config)).run();
}

}  // namespace magicvo
