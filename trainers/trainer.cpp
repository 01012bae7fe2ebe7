#include "trainers/trainer.hpp"

#include <unistd.h>

#include <atomic>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <csignal>
#include <filesystem>
#include <fstream>
#include <sstream>

#include "blas/gemm.hpp"
#include "config/config.hpp"
#include "datasets/preflight.hpp"
#include "core/error.hpp"
#include "dist/communicator.hpp"
#include "dist/gradient_exchange.hpp"
#include "io/checkpoint.hpp"
#include "io/parameter_io.hpp"
#include "optim/grad_clip.hpp"
#include "trainers/evaluation.hpp"
#include "trainers/plot.hpp"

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
void load_pretrained(MagicVO<float>& model, const std::string& path, bool say) {
  const Hdf5File file(path, Hdf5File::Mode::kRead);
  load_parameters(file, "", model.encoder().parameters(), /*strict=*/false);
  const bool whole = file.exists("/" + model.lstm().parameters().front()->name) ||
                     file.exists("/" + model.head().parameters().front()->name);
  if (whole) {
    load_parameters(file, "", model.lstm().parameters(), /*strict=*/false);
    load_parameters(file, "", model.head().parameters(), /*strict=*/false);
  }
  if (say) fmt::print("{}: {} loaded\n", path, whole ? "every parameter (the encoder, the Bi-LSTM, the head)" : "the encoder");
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

// Nothing is computed before the output folder is known to take files.
void check_writable(const std::string& folder) {
  std::error_code error;
  fs::create_directories(folder, error);
  if (error) fail("output folder {}: cannot create it ({})", folder, error.message());
  const fs::path probe = fs::path(folder) / (".magicvo-write-test-" + std::to_string(::getpid()));
  {
    std::ofstream file(probe);
    file << "x";
    file.close();
    if (!file) fail("output folder {}: cannot write files there", folder);
  }
  fs::remove(probe, error);
}

// On resume the logs keep the rows up to the checkpoint's step (or epoch), so that rows written
// after it by a run that was killed are not repeated.
void truncate_log(const std::string& path, size_t column, uint64_t last) {
  std::ifstream in(path);
  if (!in) return;
  std::string header, line, kept;
  std::getline(in, header);
  while (std::getline(in, line)) {
    std::istringstream fields(line);
    std::string field;
    for (size_t c = 0; c <= column; ++c) std::getline(fields, field, ',');
    char* end = nullptr;
    const unsigned long long value = std::strtoull(field.c_str(), &end, 10);
    if (end == field.c_str() || value > last) break;
    kept += line + "\n";
  }
  in.close();
  const std::string temporary = path + ".tmp";  // replaced whole, so a kill here loses nothing
  std::ofstream(temporary, std::ios::trunc) << header << "\n" << kept;
  fs::rename(temporary, path);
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
void check_ranks_agree(Communicator& world, MagicVO<float>& model, uint64_t step) {
  const ParameterList<float> parameters = model.parameters();
  std::vector<const Tensor<float>*> values;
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
  if (!world.distributed()) return spec;
  if (spec.empty()) spec = configured;
  std::vector<std::string> listed;
  std::stringstream items(spec);
  for (std::string item; std::getline(items, item, ',');)
    if (!item.empty()) listed.push_back(item);
  if (!listed.empty()) return listed[size_t(world.local_rank()) % listed.size()];
  const std::vector<DeviceEntry> devices = enumerate_devices();
  std::vector<std::string> gpus;
  for (const auto& entry : devices)
    if (entry.is_gpu) gpus.push_back(entry.index_label());
  return gpus.empty() ? devices.at(0).index_label() : gpus[size_t(world.local_rank()) % gpus.size()];
}

TrainResult run_training(const TrainOptions& o) {
  Communicator& world = Communicator::world();
  const bool root = world.is_root();  // the one rank that writes checkpoints, logs and plots, and prints
  Config config = load_config(o.config);
  world.set_timeout(config.distributed.timeout_seconds);
  if (!o.data.empty()) config.data.root = o.data;
  if (!o.pretrained.empty()) config.train.pretrained = o.pretrained;
  if (o.freeze_encoder) config.train.freeze_encoder = true;
  if (o.max_steps) config.train.max_steps = o.max_steps;
  if (root) check_writable(o.out);
  const DataConfig& d = config.data;
  const TrainConfig& tc = config.train;
  const auto start_time = std::chrono::steady_clock::now();
  auto elapsed = [&] { return std::chrono::duration<double>(std::chrono::steady_clock::now() - start_time).count(); };

  // A resumed run must be the same run: settled before any data is read.
  TrainingState state;
  if (!o.resume.empty()) {
    state = read_checkpoint_state(o.resume);
    compare_with_checkpoint(config, state, o);
  }

  // Data: every sequence is checked before anything is computed.
  auto train_split = std::make_shared<Split>(open_split(d.root, parse_sequence_list(d.train), true, d.camera));
  // Relative-pose statistics of the training split: the head's output standardisation and the
  // mean-motion baseline of validation.
  const MotionStatistics motion = motion_statistics(*train_split);
  std::shared_ptr<Split> validation_split;
  if (tc.validate)
    validation_split = std::make_shared<Split>(open_split(d.root, parse_sequence_list(d.validate), true, d.camera));
  const FrameSize size{config.model.input_width, config.model.input_height};
  // Every image header, before step 1 (a fingerprint beside the data makes the second run quick).
  // The root goes first, so that the other ranks find its fingerprint and statistics cache.
  NormalizationStats stats;
  auto check_data = [&] {
    preflight_images(train_split->sequences, d.root);
    if (validation_split) preflight_images(validation_split->sequences, d.root);
    if (!o.resume.empty())
      stats.mean = state.mean, stats.std = state.std, stats.frames = state.stats_frames;
    else if (root)
      stats = cached_stats(d.root, train_split->sequences, size, d.stats_every);
  };
  if (root) check_data();
  // The root's turn may take long (every image's header, the statistics): a day's deadline.
  if (world.distributed()) world.barrier("checking the data", std::max(world.timeout(), 86400.0));
  if (!root) check_data();
  if (world.distributed() && o.resume.empty()) stats = shared_stats(world, stats);

  Context context = Context::open(device_of_rank(world, o.device, config.distributed.devices));
  set_gemm_backend(context, config.gemm_backend);
  MagicVO<float> model(context, config.model);
  model.init_default(config.seed);
  if (!tc.pretrained.empty() && o.resume.empty()) load_pretrained(model, tc.pretrained, root);
  ParameterList<float> trained = model.parameters();
  if (tc.freeze_encoder) {
    model.set_encoder_frozen(true);
    trained = model.lstm().parameters();
    for (auto* p : model.head().parameters()) trained.push_back(p);
  }
  LoaderOptions loader_options{d.batch,       d.steps,      d.stride,    config.seed, d.shuffle,
                               d.prefetch,    d.cache_frames, world.rank(), world.size()};
  WindowLoader loader(train_split, size, stats, loader_options, LoaderPosition{state.loader_epoch, state.loader_window});
  // A schedule spans the configured epochs (not --max-steps), so a resumed run follows the same curve.
  config.optimizer.schedule_steps = tc.epochs * loader.batches_per_epoch();
  auto optimizer = make_optimizer<float>(config.optimizer, trained);
  if (!o.resume.empty()) {
    load_checkpoint(o.resume, model, optimizer.get());  // with the head's output standardisation
  } else {
    if (config.model.standardize_pose) {
      PoseVector scale = motion.std;
      for (auto& s : scale) s = s > 0 ? s : 1.0;  // a constant component keeps its scale
      model.head().set_output_standardization(motion.mean, scale);
    }
    state.rng = RandomStream{config.seed, 0};
    state.mean = stats.mean, state.std = stats.std, state.stats_frames = stats.frames;
  }
  state.config_text = config_to_yaml(config);  // every key, with the command line's overrides
  state.motion_mean = motion.mean, state.motion_std = motion.std;  // so eval needs no training data
  // Data-parallel: each rank's gradients of its share, summed over the ranks in a fixed order.
  std::unique_ptr<GradientExchange<float>> exchange;
  if (world.distributed()) {
    if (d.batch < size_t(world.size()))
      fmt::print(stderr, "warning: data.batch = {} is smaller than the {} ranks: some ranks compute nothing\n", d.batch,
                 world.size());
    exchange = std::make_unique<GradientExchange<float>>(
        world, trained, ExchangeOptions{size_t(config.distributed.bucket_mb * 1048576.0), config.distributed.overlap});
  }

  const PoseVector& mean = motion.mean;  // the mean-motion baseline of validation

  TrainResult result;
  result.last_checkpoint = (fs::path(o.out) / "last.h5").string();
  result.best_checkpoint = (fs::path(o.out) / "best.h5").string();
  const std::string log_path = (fs::path(o.out) / "train_log.csv").string();
  const std::string validation_path = (fs::path(o.out) / "validation_log.csv").string();
  const bool fresh_logs = o.resume.empty() || !fs::exists(log_path);
  if (!fresh_logs && root) {
    truncate_log(log_path, 0, state.step);
    truncate_log(validation_path, 0, state.epoch);
  }
  // The other ranks' logs go nowhere.
  std::ofstream log, validation_log;
  if (root) {
    log.open(log_path, fresh_logs ? std::ios::trunc : std::ios::app);
    validation_log.open(validation_path, fresh_logs ? std::ios::trunc : std::ios::app);
    if (!log || !validation_log) fail("{}: cannot write the logs", o.out);
  }
  if (fresh_logs && root) {
    log << "step,epoch,loss,grad_norm,pairs_per_second,seconds,learning_rate\n";
    validation_log << "epoch,step,loss,t_rel_percent,r_rel_deg_per_100m,ate_m\n";
  }
  // The loss curve is drawn from the logs, so a resumed run's plot shows the whole run.
  auto draw_curves = [&] {
    if (!root) return;
    log.flush();
    validation_log.flush();
    Series train{"training loss (step)", {}, {}, {200, 100, 40}}, valid{"validation loss (epoch end)", {}, {}, {40, 40, 200}, true};
    std::ifstream in(log_path);
    std::string line;
    std::getline(in, line);
    while (std::getline(in, line)) {
      double step = 0, epoch = 0, loss = 0;
      if (std::sscanf(line.c_str(), "%lf,%lf,%lf", &step, &epoch, &loss) == 3) train.x.push_back(step), train.y.push_back(loss);
    }
    std::ifstream vin(validation_path);
    std::getline(vin, line);
    while (std::getline(vin, line)) {
      double epoch = 0, step = 0, loss = 0;
      if (std::sscanf(line.c_str(), "%lf,%lf,%lf", &epoch, &step, &loss) == 3) valid.x.push_back(step), valid.y.push_back(loss);
    }
    PlotOptions plot;
    plot.title = "MagicVO training";
    plot.x_label = "step";
    plot.y_label = "loss (eq. 5)";
    plot.log_y = true;
    write_plot((fs::path(o.out) / "loss.png").string(), {train, valid}, plot);
  };
  auto save = [&](const std::string& path) {
    if (!root) return;
    // Never write a checkpoint that could not be resumed from: every weight must be finite.
    const ParameterList<float> parameters = model.parameters();
    std::vector<const Tensor<float>*> values;
    for (auto* p : parameters) values.push_back(&p->value);
    const std::vector<double> sums = sums_of_squares(values);
    for (size_t i = 0; i < parameters.size(); ++i)
      if (!std::isfinite(sums[i]))
        fail("step {}: parameter {} is not finite (tensor: {}); stopping without overwriting {}", state.step,
             parameters[i]->name, parameters[i]->name, path);
    state.loader_epoch = loader.position().epoch;
    state.loader_window = loader.position().window;
    save_checkpoint(path, model, optimizer.get(), state);
  };

  const size_t per_epoch = loader.batches_per_epoch();
  const bool terminal = root && !o.quiet && ::isatty(STDERR_FILENO);
  const bool quiet = o.quiet || !root;
  if (world.distributed())
    fmt::print("rank {} of {} (local {}): {}\n", world.rank(), world.size(), world.local_rank(), context.info().name);
  if (root)
    fmt::print("training {} ({} parameters) on {}{}: {} windows of T={} in {} sequences, {} steps per epoch, epochs "
               "{}..{}\n",
               o.config, model.parameter_count(), context.info().name,
               world.distributed()
                   ? fmt::format(" and {} more ranks (batch {} split over {}, gradients summed in {} buckets{})",
                                 world.size() - 1, d.batch, world.size(), exchange->bucket_count(),
                                 config.distributed.overlap ? " during backward" : " after backward")
                   : std::string(),
               loader.windows_per_epoch(), d.steps, train_split->sequences.size(), per_epoch, state.epoch + 1,
               tc.epochs);
  std::fflush(stdout);
  StopOnSignal signals;
  double recent_rate = 0;
  const uint64_t first_step = state.step;
  if (state.epoch >= tc.epochs && root)
    fmt::print("nothing to train: {} has completed {} of train.epochs = {}\n", o.resume, state.epoch, tc.epochs);
  while (state.epoch < tc.epochs) {
    const auto step_start = std::chrono::steady_clock::now();
    const Batch batch = loader.next();
    // A rank whose share of this batch is empty (a last batch smaller than the ranks) adds zeros.
    const Tensor<float> frames =
        batch.batch ? Tensor<float>::from_host(
                          context, {batch.batch, d.steps + 1, config.model.frame_channels, size.height, size.width},
                          batch.frames)
                    : Tensor<float>();
    const Tensor<float> targets =
        batch.batch ? Tensor<float>::from_host(context, {batch.batch, d.steps, 6}, batch.targets) : Tensor<float>();
    RandomStream stream = state.rng;
    if (exchange) stream.batch_first = batch.first_in_batch, stream.batch_total = batch.global_batch;
    const StepResult step =
        training_step(model, *optimizer, frames, targets, stream, config.loss, config.clip, exchange.get());
    stream.batch_first = stream.batch_total = 0;
    auto last_good = [&] {
      return fs::exists(result.last_checkpoint) ? result.last_checkpoint : std::string("(none written yet)");
    };
    if (!step.non_finite.empty())
      fail("step {}: {} is not finite (tensor: {}); the update was not applied; stopping, {} is the last good checkpoint",
           state.step + 1, step.non_finite == "loss" ? fmt::format("the loss ({})", step.loss) : "a gradient",
           step.non_finite, last_good());
    state.rng = stream;
    ++state.step;
    const double step_seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - step_start).count();
    const double rate = double(batch.global_batch * d.steps) / step_seconds;
    recent_rate = recent_rate == 0 ? rate : 0.9 * recent_rate + 0.1 * rate;
    if (root)
      log << fmt::format("{},{},{:.6g},{:.6g},{:.3f},{:.3f},{:.6g}\n", state.step, batch.epoch + 1, step.loss,
                       step.grad_norm, rate, elapsed(), scheduled_learning_rate(config.optimizer, state.step));
    if (root) log.flush();  // a killed run's log shows every step it finished
    const size_t in_epoch = batch.last_in_epoch ? per_epoch : size_t(batch.after.window / d.batch);
    const double steps_left = double(per_epoch - in_epoch) + double(tc.epochs - batch.epoch - 1) * per_epoch;
    const std::string progress =
        fmt::format("epoch {}/{} step {}/{} loss {:.4f} | {:.1f} pairs/s | left {}", batch.epoch + 1, tc.epochs,
                    in_epoch, per_epoch, step.loss, recent_rate, format_duration(steps_left * d.batch * d.steps / recent_rate));
    if (terminal)
      fmt::print(stderr, "\r{:<100}", progress);
    else if (!quiet && (state.step % 50 == 0 || batch.last_in_epoch)) {
      fmt::print("{}\n", progress);
      std::fflush(stdout);  // lines reach a log file as they happen
    }

    bool wrote = false;
    if (batch.last_in_epoch) {
      state.epoch = batch.epoch + 1;
      if (terminal) fmt::print(stderr, "\n");
      if (validation_split) {
        const size_t window = tc.inference_window ? tc.inference_window : d.steps;
        const Evaluation e = evaluate_split(model, *validation_split, size, stats, window, d.batch, mean,
                                            config.loss.rotation_weight, &world);
        if (root)
          validation_log << fmt::format("{},{},{:.6g},{:.6g},{:.6g},{:.6g}\n", state.epoch, state.step, e.loss,
                                      e.model.t_rel_percent, e.model.r_rel_deg_per_100m, e.model.ate_m);
        // The KITTI t_rel when the sequences are long enough for 100 m segments, else the loss.
        const double score = e.model.segments > 0 ? e.model.t_rel_percent : e.loss;
        const std::string kitti = e.model.segments > 0
                                      ? fmt::format("t_rel {:.2f} %, r_rel {:.2f} deg/100 m ({} segments)",
                                                    e.model.t_rel_percent, e.model.r_rel_deg_per_100m, e.model.segments)
                                      : std::string("t_rel n/a (sequences shorter than 100 m)");
        if (root)
          fmt::print("epoch {} validation: loss {:.4f}, {}{}\n", state.epoch, e.loss, kitti,
                     score < state.best_score ? " - best so far" : "");
        std::fflush(stdout);
        if (score < state.best_score) {
          state.best_score = score;
          save(result.best_checkpoint);
        }
      }
      save(result.last_checkpoint);
      wrote = true;
      draw_curves();
    } else if (state.step % tc.checkpoint_every == 0) {
      save(result.last_checkpoint);
      wrote = true;
    }
    if (world.distributed() && config.distributed.check_every && state.step % config.distributed.check_every == 0)
      check_ranks_agree(world, model, state.step);
    const bool step_limit = tc.max_steps && state.step - first_step >= tc.max_steps;
    // Every rank decides on the root's clock, and stops after the same step when any rank got a signal.
    bool out_of_time = tc.time_budget_minutes > 0 && elapsed() > 60 * tc.time_budget_minutes;
    int signal_seen = stop_signal, signal_rank = world.rank();
    if (world.distributed()) {
      const int mine[2] = {stop_signal, out_of_time ? 1 : 0};
      const auto all = world.gather_all(mine, sizeof mine, "agreeing whether to stop");
      out_of_time = reinterpret_cast<const int*>(all[0].data())[1] != 0;
      signal_seen = 0;
      for (size_t r = 0; r < all.size() && !signal_seen; ++r)
        if (const int s = reinterpret_cast<const int*>(all[r].data())[0]) signal_seen = s, signal_rank = int(r);
    }
    if (signal_seen || step_limit || out_of_time) {
      if (!wrote) save(result.last_checkpoint);
      draw_curves();
      if (terminal) fmt::print(stderr, "\n");
      const std::string why = signal_seen ? fmt::format("signal {}{}", signal_seen,
                                                        world.distributed() ? fmt::format(" to rank {}", signal_rank) : "")
                              : step_limit ? fmt::format("the step limit ({} steps)", tc.max_steps)
                                           : fmt::format("the time budget ({} min)", tc.time_budget_minutes);
      if (root)
        fmt::print("stopped by {} after step {}: checkpoint written to {} (resume with --resume {})\n", why, state.step,
                   result.last_checkpoint, result.last_checkpoint);
      result.interrupted = true;
      break;
    }
  }
  result.steps = state.step;
  result.epochs = state.epoch;
  result.best_score = state.best_score;
  result.seconds = elapsed();
  if (!result.interrupted && state.step > first_step && root)
    fmt::print("finished {} epochs, {} steps in {}: {} (best: {})\n", state.epoch, state.step,
               format_duration(result.seconds), result.last_checkpoint,
               fs::exists(result.best_checkpoint) ? result.best_checkpoint : "-");
  return result;
}

}  // namespace magicvo
