// `magicvo train`, `magicvo eval` and `magicvo predict`.
#include <fmt/format.h>

#include <unistd.h>

#include <algorithm>
#include <filesystem>
#include <optional>
#include <sstream>

#include "blas/gemm.hpp"
#include "trainers/config.hpp"
#include "datasets/footage.hpp"
#include "datasets/preflight.hpp"
#include "datasets/tum.hpp"
#include "core/error.hpp"
#include "trainers/checkpoint.hpp"
#include "io/output_file.hpp"
#include "trainers/cli/commands.hpp"
#include "trainers/evaluation.hpp"
#include "trainers/trainer.hpp"

namespace magicvo::cli {

namespace fs = std::filesystem;

namespace {

void add_train_command(CLI::App& app) {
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
  train->add_option("--max-steps", t->max_steps, "stop after this many steps of this invocation, with a checkpoint (a resume counts from its checkpoint); 0: no limit")
      ->check(not_negative());
  train->add_flag("--allow-config-change", t->allow_config_change,
                  "resume even where the configuration differs from the checkpoint's in the model, data or optimizer");
  train->add_flag("--quiet,-q", t->quiet, "no progress line");
  train->add_flag("--overwrite", t->overwrite,
                  "start over in an --out that holds a run (its checkpoints and logs are removed), or resume an older "
                  "checkpoint over a newer run there");
  auto seeds = std::make_shared<std::string>();
  train->add_option("--seeds", *seeds,
                    "one run per seed (model.seed), one after the other, into <out>/seed_<N>: e.g. 1,2,3 (score them "
                    "together with eval --checkpoint A --checkpoint B ...)");
  train->callback([t, seeds] {
    if (seeds->empty()) return void(run_training(*t));
    if (!t->resume.empty())
      fail("--seeds with --resume: resume one seed's run with --resume <out>/seed_<N>/last.h5 --out <out>/seed_<N>");
    std::vector<uint64_t> values;
    std::string text = *seeds;
    std::replace(text.begin(), text.end(), ',', ' ');
    std::istringstream tokens(text);
    for (std::string token; tokens >> token;) {
      if (token.find_first_not_of("0123456789") != std::string::npos || token.size() > 19)
        fail("--seeds {}: '{}' is not a seed (a whole number from 0 to 10^19 - 1)", *seeds, token);
      values.push_back(std::stoull(token));
    }
    if (values.empty()) fail("--seeds '{}': no seed", *seeds);
    for (size_t i = 0; i < values.size(); ++i)
      for (size_t j = 0; j < i; ++j)
        if (values[i] == values[j]) fail("--seeds {}: seed {} is named twice", *seeds, values[i]);
    const std::string out = t->out;
    std::vector<std::string> checkpoints;
    for (const uint64_t seed : values) {
      TrainOptions options = *t;
      options.seed = seed;
      options.out = (fs::path(out) / fmt::format("seed_{}", seed)).string();
      fmt::print("seed {} of {} ({}): {}\n", checkpoints.size() + 1, values.size(), seed, options.out);
      const TrainResult result = run_training(options);
      checkpoints.push_back(fs::exists(result.best_checkpoint) ? result.best_checkpoint : result.last_checkpoint);
      if (result.signalled)
        fail("the seeds' runs stopped at seed {} by a signal ({} of {} ran; resume it with --resume {} --out {})", seed,
             checkpoints.size(), values.size(), result.last_checkpoint, options.out);
    }
    std::string arguments;
    for (const auto& checkpoint : checkpoints) arguments += " --checkpoint " + checkpoint;
    fmt::print("{} runs in {}; score them together with: magicvo eval{}\n", values.size(), out, arguments);
  });
}

struct EvalOptions {
  std::vector<std::string> checkpoints;
  std::string data, sequences = "03,05,07,09", out, device, align = "none", format = "kitti", summary;
  int window = -1;
};

// One checkpoint's eval into `out`: its table printed, its files written.
Evaluation evaluate_checkpoint(const EvalOptions& e, const std::string& checkpoint, const std::string& out,
                               Alignment alignment, PoseFormat format) {
  LoadedModel loaded = load_trained_model(checkpoint, e.device);
  DataConfig& d = loaded.config.data;
  if (!e.data.empty()) d.root = e.data;
  // The checkpoint's data.root is the path its training was given: a relative one is read from
  // this command's folder, which need not be the one it trained in. Said, with the way out.
  const std::vector<std::string> ids = parse_sequence_list(e.sequences);
  Split split;
  try {
    split = open_split(d.root, ids, true, sequence_source(d));
  } catch (const Error& error) {
    if (!e.data.empty()) throw;
    fail("{}: the dataset is the checkpoint's data.root, '{}'{}: {} (--data names another)", checkpoint, d.root,
         fs::path(d.root).is_relative() ? ", a relative path, read here from " + fs::current_path().string() : "",
         error.what());
  }
  preflight_images(split.sequences, d.root);
  // The mean-motion baseline: the training split's motion, from the checkpoint (older ones: from
  // the training sequences, which must then be in the data folder too).
  PoseVector baseline{};
  if (loaded.motion_mean) {
    baseline = *loaded.motion_mean;
  } else {
    try {
      baseline = mean_motion(open_split(d.root, parse_sequence_list(d.train), true, sequence_source(d)));
    } catch (const Error& error) {
      fail("{} was written before checkpoints kept the training split's motion (/motion/mean), so the mean-motion "
           "baseline needs its training sequences ({}) in {}: {}",
           checkpoint, d.train, d.root, error.what());
    }
  }
  // Before any work: no file eval writes may be one it reads (`--out <root>/poses` would replace
  // the ground truth with the estimate, and the next eval would score it against itself).
  std::vector<NamedPath> inputs = {{"the checkpoint", checkpoint}}, outputs;
  for (const auto& s : split.sequences) {
    for (const auto& [what, file] : s.files) inputs.push_back({"the " + what + " of " + s.id, file});
    for (const auto& image : s.images) inputs.push_back({"a frame of " + s.id, image});
    for (const char* suffix : {".txt", "_trajectory.png", "_errors.png", "_gt.txt"})
      if (format == PoseFormat::kTum || std::string(suffix) != "_gt.txt")
        outputs.push_back({"eval's output", (fs::path(out) / (s.id + suffix)).string()});
  }
  outputs.push_back({"eval's output", (fs::path(out) / "results.json").string()});
  check_outputs_apart(inputs, outputs);
  const size_t window = e.window >= 0 ? size_t(e.window) : loaded.default_window();
  check_prediction_memory(*loaded.model, split.sequences, window, inference_batch(loaded.config), "eval");
  const FrameSize size = frame_size(loaded.config);
  const Evaluation evaluation = evaluate_split(*loaded.model, split, size, loaded.stats, window, inference_batch(loaded.config),
                                               baseline, loaded.config.loss.rotation_weight, nullptr, alignment);
  write_evaluation(evaluation, split, out, format);
  fmt::print("{} on {} (inference window {}):\n{}", checkpoint, d.root,
             window == 0 ? std::string("whole sequence") : fmt::format("{} pairs", window), format_table(evaluation));
  fmt::print("trajectories, plots and results.json in {}\n", out);
  return evaluation;
}

void add_eval_command(CLI::App& app) {
  auto* eval = app.add_subcommand("eval", "Evaluate a checkpoint on sequences with ground truth (the paper's Table 2)");
  auto e = std::make_shared<EvalOptions>();
  eval->add_option("--checkpoint", e->checkpoints,
                   "a checkpoint (best.h5 or last.h5); several (--checkpoint A --checkpoint B: the runs of several "
                   "seeds) are each evaluated, then summarised as mean and standard deviation")
      ->required()
      ->check(CLI::ExistingFile);
  eval->add_option("--summary", e->summary, "several checkpoints: write their summary here too (JSON)");
  eval->add_option("--data", e->data, "dataset folder (default: the checkpoint's data.root)");
  eval->add_option("--sequences", e->sequences, "sequences to evaluate");
  eval->add_option("--out,-o", e->out, "folder for XX.txt, plots and results.json (default: <checkpoint folder>/eval)");
  eval->add_option("--window", e->window,
                   "pairs per forward pass; 0: the whole sequence at once (default: train.inference_window, else T)")
      ->check(not_negative());
  eval->add_option("--align", e->align,
                   "fit each trajectory (the model's and the baselines') to its ground truth before scoring it: " +
                       enum_choices<Alignment>() + " (kitti-odom-eval's; see `magicvo metrics`)");
  eval->add_option("--format", e->format,
                   "the trajectories' format: kitti (XX.txt) or tum (XX.txt and the ground truth as XX_gt.txt, "
                   "times from times.txt; what evo_ape tum reads)");
  add_device_option(*eval, e->device);
  eval->callback([e] {
    const Alignment alignment = parse_enum<Alignment>(e->align, "--align");
    const PoseFormat format = parse_enum<PoseFormat>(e->format, "--format");
    // One checkpoint: into --out (default <its folder>/eval). Several: each into <its folder>/eval,
    // or with --out into <out>/<its folder's name>, and no two into one folder.
    std::vector<std::string> outs;
    for (const auto& checkpoint : e->checkpoints) {
      const fs::path folder = fs::absolute(checkpoint).parent_path();
      outs.push_back(e->checkpoints.size() == 1 ? (e->out.empty() ? (folder / "eval").string() : e->out)
                                                : (e->out.empty() ? folder / "eval" : fs::path(e->out) / folder.filename())
                                                      .string());
      for (size_t i = 0; i + 1 < outs.size(); ++i)
        if (fs::path(outs[i]).lexically_normal() == fs::path(outs.back()).lexically_normal())
          fail("eval: {} and {} would both be written to {}: give checkpoints of different runs (folders)",
               e->checkpoints[i], checkpoint, outs.back());
    }
    if (e->checkpoints.size() == 1 && !e->summary.empty()) fail("eval: --summary is for several checkpoints");
    if (!e->summary.empty()) {
      std::vector<NamedPath> inputs;
      for (const auto& checkpoint : e->checkpoints) inputs.push_back({"a checkpoint", checkpoint});
      check_outputs_apart(inputs, {{"--summary", e->summary}});
    }
    std::vector<Evaluation> evaluations;
    for (size_t i = 0; i < e->checkpoints.size(); ++i)
      evaluations.push_back(evaluate_checkpoint(*e, e->checkpoints[i], outs[i], alignment, format));
    if (evaluations.size() < 2) return;
    std::vector<std::string> names;
    for (const auto& checkpoint : e->checkpoints) names.push_back(fs::absolute(checkpoint).parent_path().filename().string());
    fmt::print("\n{}", format_summary(names, evaluations));
    if (!e->summary.empty()) {
      write_file(e->summary, summary_json(names, e->checkpoints, evaluations) + "\n", "eval's summary");
      fmt::print("summary in {}\n", e->summary);
    }
  });
}

void add_predict_command(CLI::App& app) {
  auto* predict = app.add_subcommand(
      "predict", "Poses of frames without ground truth: a KITTI sequence, a folder of images or a video (KITTI format)");
  struct PredictOptions {
    std::string checkpoint, sequence, images, video, crop, out, plot, device, format = "kitti", times;
    double fps = 10;
    int window = -1;
  };
  auto p = std::make_shared<PredictOptions>();
  predict->add_option("--checkpoint", p->checkpoint, "a checkpoint")->required()->check(CLI::ExistingFile);
  auto* sequence_option = predict->add_option("--sequence", p->sequence, "a sequence folder: <root>/sequences/XX");
  auto* images_option =
      predict->add_option("--images", p->images, "a folder of frames in any naming (natural order: 2 before 10)");
  auto* video_option = predict->add_option("--video", p->video, "a video file (what OpenCV's FFmpeg backend reads)");
  sequence_option->excludes(images_option)->excludes(video_option);
  images_option->excludes(video_option);
  auto* fps_option =
      predict->add_option("--fps", p->fps, "video: frames per second to take (KITTI's rate, 10, by default, or every "
                                           "frame of a slower video; 0: every frame)")
          ->check(not_negative());
  predict->add_option("--crop", p->crop, "x,y,width,height: the part of each frame the model sees (images, video)");
  predict->add_option("--out,-o", p->out, "the poses file to write")->required();
  predict->add_option("--plot", p->plot, "the x-z plot (default: beside --out, <name>_trajectory.png)");
  predict->add_option("--window", p->window, "pairs per forward pass; 0: the whole sequence")
      ->check(not_negative());
  predict->add_option("--format", p->format, "kitti (12 numbers a line) or tum (time, position, quaternion: evo's tum)");
  predict->add_option("--times", p->times,
                      "a file of one time (s) per frame, for --format tum (default: the sequence's times.txt, the "
                      "video's frame times, or the images' names where they are times)")
      ->check(CLI::ExistingFile);
  add_device_option(*predict, p->device);
  predict->callback([p, fps_option] {
    const bool fps_given = fps_option->count() > 0;
    if (p->sequence.empty() + p->images.empty() + p->video.empty() != 2)
      fail("predict: give one of --sequence, --images and --video");
    if (!p->sequence.empty() && !p->crop.empty()) fail("predict: --crop is for --images and --video");
    const PoseFormat format = parse_enum<PoseFormat>(p->format, "--format");
    if (!p->times.empty() && format != PoseFormat::kTum) fail("predict: --times is for --format tum");
    LoadedModel loaded = load_trained_model(p->checkpoint, p->device);
    KittiSequence sequence;
    std::string what;
    // Frames decoded from a video, or cropped, go to a folder of their own for the run.
    const fs::path frames_folder = fs::temp_directory_path() / fmt::format("magicvo-predict-{}", ::getpid());
    struct RemoveFolder {
      fs::path path;
      ~RemoveFolder() {
        std::error_code ignored;
        fs::remove_all(path, ignored);
      }
    } remove_frames{frames_folder};
    const std::optional<Crop> crop = p->crop.empty() ? std::nullopt : std::optional<Crop>(parse_crop(p->crop));
    if (!p->sequence.empty()) {
      // ROOT/sequences/XX (KITTI's), or ROOT/XX in another layout, found from the folder.
      fs::path folder = fs::absolute(p->sequence).lexically_normal();
      if (!folder.has_filename()) folder = folder.parent_path();
      const std::string id = folder.filename().string();
      const fs::path parent = folder.parent_path();
      const bool kitti = parent.filename() == "sequences";
      const fs::path root = kitti ? parent.parent_path() : parent;
      SequenceSource source = sequence_source(loaded.config.data);
      source.layout = kitti ? DataLayout::kKitti : DataLayout::kAuto;  // the checkpoint's data may sit otherwise
      sequence = open_sequence(root.string(), id, false, source);
      preflight_images({sequence}, root.string());
      what = "sequence " + id;
    } else if (!p->images.empty()) {
      const std::vector<std::string> images = image_files_in(p->images);
      check_frames_match(images);  // frames of another size would be resized without a word
      const Footage footage = crop_images(images, frames_folder.string(), crop);
      sequence.id = fs::path(p->images).filename().string();
      sequence.images = footage.images;
      sequence.times = footage.times;
      what = fmt::format("{} images of {}", footage.images.size(), p->images);
    } else {
      const Footage footage = extract_video(p->video, frames_folder.string(), p->fps, fps_given, crop);
      sequence.id = fs::path(p->video).stem().string();
      sequence.images = footage.images;
      sequence.times = footage.times;
      what = fmt::format("{} ({} of its {} frames at {:.3g} fps, taken at {})", p->video, footage.images.size(),
                         footage.decoded, footage.source_fps,
                         footage.taken_fps > 0 ? fmt::format("{:g} fps", footage.taken_fps) : std::string("every frame"));
    }
    const std::string plot =
        !p->plot.empty() ? p->plot
                         : (fs::path(p->out).parent_path() / (fs::path(p->out).stem().string() + "_trajectory.png")).string();
    // Before any work: neither output may be an input (the checkpoint, a frame, the video, the
    // sequence's ground truth) or the other output.
    std::vector<NamedPath> inputs = {{"the checkpoint", p->checkpoint}};
    if (!p->video.empty()) inputs.push_back({"the video", p->video});
    for (const auto& image : p->images.empty() ? sequence.images : image_files_in(p->images))
      inputs.push_back({"a frame", image});
    for (const auto& [what, file] : sequence.files) inputs.push_back({"the sequence's " + what, file});
    if (!p->times.empty()) {
      inputs.push_back({"--times", p->times});
      sequence.times = read_times_file(p->times);
      if (sequence.times.size() != sequence.frames())
        fail("--times {}: {} times for {} frames (one a frame)", p->times, sequence.times.size(), sequence.frames());
    }
    if (format == PoseFormat::kTum && sequence.times.size() != sequence.frames())
      fail("predict --format tum: a time is needed for each of the {} frames, and {} gives none (their names are not "
           "times, such as TUM's 1305031102.175304.png): give --times FILE, one time in seconds a line",
           sequence.frames(), p->images);
    check_outputs_apart(inputs, {{"--out", p->out}, {"--plot", plot}});
    const DataConfig& d = loaded.config.data;
    const auto prediction = predict_with(loaded, sequence, p->window);
    write_trajectory(p->out, prediction.poses, sequence.times, format);
    write_trajectory_plot(plot, prediction.poses, fmt::format("{}: predicted by {}", sequence.id, p->checkpoint));
    fmt::print("{} poses of {} written to {} ({:.1f} m), the x-z plot to {}\n", prediction.poses.size(), what, p->out,
               trajectory_length(prediction.poses), plot);
    fmt::print("A monocular model's scale is the scale of its training data ({}): on footage from another camera, "
               "height or frame rate the metres are only as right as that resemblance.\n", d.root);
  });
}

}  // namespace

void add_train_commands(CLI::App& app) {
  add_train_command(app);
  add_eval_command(app);
  add_predict_command(app);
}

}  // namespace magicvo::cli
