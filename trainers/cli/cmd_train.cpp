// `magicvo train`, `magicvo eval` and `magicvo predict`.
#include <fmt/format.h>

#include <filesystem>

#include "blas/gemm.hpp"
#include "config/config.hpp"
#include "datasets/preflight.hpp"
#include "core/error.hpp"
#include "io/checkpoint.hpp"
#include "trainers/cli/commands.hpp"
#include "trainers/evaluation.hpp"
#include "trainers/trainer.hpp"

namespace magicvo::cli {

namespace fs = std::filesystem;

namespace {

// The model a checkpoint holds, with its configuration and input statistics.
struct LoadedModel {
  Config config;
  NormalizationStats stats;
  std::optional<PoseVector> motion_mean;  // the training split's, when the checkpoint has it
  std::unique_ptr<Context> context;
  std::unique_ptr<MagicVO<float>> model;
};

LoadedModel load_model(const std::string& checkpoint, const std::string& device) {
  LoadedModel loaded;
  const TrainingState state = read_checkpoint_state(checkpoint);
  loaded.config = parse_config(state.config_text, checkpoint + " (its /config)");
  loaded.stats.mean = state.mean, loaded.stats.std = state.std, loaded.stats.frames = state.stats_frames;
  loaded.motion_mean = state.motion_mean;
  loaded.context = std::make_unique<Context>(Context::open(device));
  // The backend a run trained with is not part of the model: a "host" run evaluates on a GPU too.
  const bool host_elsewhere = loaded.config.gemm_backend == GemmBackend::kHost && !loaded.context->info().is_cpu;
  set_gemm_backend(*loaded.context, host_elsewhere ? GemmBackend::kAuto : loaded.config.gemm_backend);
  loaded.model = std::make_unique<MagicVO<float>>(*loaded.context, loaded.config.model);
  load_checkpoint<float>(checkpoint, *loaded.model, nullptr);
  return loaded;
}

}  // namespace

void add_train_commands(CLI::App& app) {
  auto* train = app.add_subcommand("train", "Train MagicVO on a KITTI-layout dataset");
  auto t = std::make_shared<TrainOptions>();
  train->add_option("--config,-c", t->config, "configuration (configs/*.yaml)")->required()->check(CLI::ExistingFile);
  train->add_option("--resume", t->resume, "continue from this checkpoint (last.h5)")->check(CLI::ExistingFile);
  add_device_option(*train, t->device);
  train->add_option("--out,-o", t->out, "output folder: checkpoints, logs, plots");
  train->add_option("--data", t->data, "dataset folder (overrides data.root)");
  train->add_option("--pretrained", t->pretrained, "FlowNetS encoder weights, HDF5 (scripts/convert_flownet.py)")
      ->check(CLI::ExistingFile);
  train->add_flag("--freeze-encoder", t->freeze_encoder, "keep the encoder's weights fixed");
  train->add_option("--max-steps", t->max_steps, "stop after this many steps (with a checkpoint)")
      ->check(CLI::NonNegativeNumber);
  train->add_flag("--allow-config-change", t->allow_config_change,
                  "resume even where the configuration differs from the checkpoint's in the model, data or optimizer");
  train->add_flag("--quiet,-q", t->quiet, "no progress line");
  train->callback([t] { run_training(*t); });

  auto* eval = app.add_subcommand("eval", "Evaluate a checkpoint on sequences with ground truth (the paper's Table 2)");
  struct EvalOptions {
    std::string checkpoint, data, sequences = "03,05,07,09", out, device;
    int window = -1;
  };
  auto e = std::make_shared<EvalOptions>();
  eval->add_option("--checkpoint", e->checkpoint, "a checkpoint (best.h5 or last.h5)")->required()->check(CLI::ExistingFile);
  eval->add_option("--data", e->data, "dataset folder (default: the checkpoint's data.root)");
  eval->add_option("--sequences", e->sequences, "sequences to evaluate");
  eval->add_option("--out,-o", e->out, "folder for XX.txt, plots and results.json (default: <checkpoint folder>/eval)");
  eval->add_option("--window", e->window,
                   "pairs per forward pass; 0: the whole sequence at once (default: train.inference_window, else T)")
      ->check(CLI::NonNegativeNumber);
  add_device_option(*eval, e->device);
  eval->callback([e] {
    LoadedModel loaded = load_model(e->checkpoint, e->device);
    DataConfig& d = loaded.config.data;
    if (!e->data.empty()) d.root = e->data;
    const Split split = open_split(d.root, parse_sequence_list(e->sequences), true, d.camera);
    preflight_images(split.sequences, d.root);
    // The mean-motion baseline: the training split's motion, from the checkpoint (older ones: from
    // the training sequences, which must then be in the data folder too).
    PoseVector baseline{};
    if (loaded.motion_mean) {
      baseline = *loaded.motion_mean;
    } else {
      try {
        baseline = mean_motion(open_split(d.root, parse_sequence_list(d.train), true, d.camera));
      } catch (const Error& error) {
        fail("{} was written before checkpoints kept the training split's motion (/motion/mean), so the mean-motion "
             "baseline needs its training sequences ({}) in {}: {}",
             e->checkpoint, d.train, d.root, error.what());
      }
    }
    const size_t window = e->window >= 0 ? size_t(e->window)
                          : loaded.config.train.inference_window ? loaded.config.train.inference_window
                                                                 : d.steps;
    const FrameSize size{loaded.config.model.input_width, loaded.config.model.input_height};
    const Evaluation evaluation = evaluate_split(*loaded.model, split, size, loaded.stats, window, d.batch,
                                                 baseline, loaded.config.loss.rotation_weight);
    const std::string out = e->out.empty() ? (fs::path(e->checkpoint).parent_path() / "eval").string() : e->out;
    write_evaluation(evaluation, out);
    fmt::print("{} on {} (inference window {}):\n{}", e->checkpoint, d.root,
               window == 0 ? std::string("whole sequence") : fmt::format("{} pairs", window), format_table(evaluation));
    fmt::print("trajectories, plots and results.json in {}\n", out);
  });

  auto* predict = app.add_subcommand("predict", "Poses for a sequence without ground truth (KITTI format)");
  struct PredictOptions {
    std::string checkpoint, sequence, out, device;
    int window = -1;
  };
  auto p = std::make_shared<PredictOptions>();
  predict->add_option("--checkpoint", p->checkpoint, "a checkpoint")->required()->check(CLI::ExistingFile);
  predict->add_option("--sequence", p->sequence, "a sequence folder: <root>/sequences/XX")->required();
  predict->add_option("--out,-o", p->out, "the poses file to write")->required();
  predict->add_option("--window", p->window, "pairs per forward pass; 0: the whole sequence")
      ->check(CLI::NonNegativeNumber);
  add_device_option(*predict, p->device);
  predict->callback([p] {
    LoadedModel loaded = load_model(p->checkpoint, p->device);
    const fs::path folder = fs::absolute(p->sequence).lexically_normal();
    const std::string id = (folder.has_filename() ? folder : folder.parent_path()).filename().string();
    const fs::path root = (folder.has_filename() ? folder : folder.parent_path()).parent_path().parent_path();
    const KittiSequence sequence = open_sequence(root.string(), id, false, loaded.config.data.camera);
    preflight_images({sequence}, root.string());
    const DataConfig& d = loaded.config.data;
    const size_t window = p->window >= 0 ? size_t(p->window)
                          : loaded.config.train.inference_window ? loaded.config.train.inference_window
                                                                 : d.steps;
    const FrameSize size{loaded.config.model.input_width, loaded.config.model.input_height};
    const auto prediction = predict_sequence(*loaded.model, sequence, size, loaded.stats, window, d.batch);
    write_poses_file(p->out, prediction.poses);
    fmt::print("{} poses of sequence {} written to {} ({:.1f} m)\n", prediction.poses.size(), id, p->out,
               trajectory_length(prediction.poses));
  });
}

}  // namespace magicvo::cli
