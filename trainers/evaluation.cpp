#include "trainers/evaluation.hpp"

#include <cstring>

#include <fmt/format.h>
#include <fmt/ranges.h>
#include <nlohmann/json.hpp>

#include <cmath>
#include <optional>
#include <filesystem>
#include <fstream>

#include <algorithm>

#include "blas/gemm.hpp"
#include "datasets/windows.hpp"
#include "core/error.hpp"
#include "io/output_file.hpp"
#include "trainers/checkpoint.hpp"
#include "trainers/open_model.hpp"
#include "trainers/plot.hpp"

namespace magicvo {

namespace fs = std::filesystem;

LoadedModel load_trained_model(const std::string& checkpoint, const std::string& device) {
  LoadedModel loaded;
  const TrainingState state = read_checkpoint_state(checkpoint);
  loaded.config = parse_config(state.config_text, checkpoint + " (its /config)");
  loaded.motion_mean = state.motion_mean;
  OpenModel<float> opened = open_model<float>(device, loaded.config, GemmChoice::kTrained);
  loaded.context = std::move(opened.context), loaded.model = std::move(opened.model);
  load_checkpoint<float>(checkpoint, *loaded.model, nullptr);
  loaded.stats = input_normalization(loaded.model->constants(), state.stats_frames);
  return loaded;
}

SequencePrediction predict_with(LoadedModel& loaded, const KittiSequence& sequence, int window) {
  if (window < -1) fail("predict: window {}: give -1 (the checkpoint's default), 0 or a number of pairs", window);
  const size_t pairs_per_pass = window >= 0 ? size_t(window) : loaded.default_window();
  const size_t batch = inference_batch(loaded.config);
  check_prediction_memory(*loaded.model, {sequence}, pairs_per_pass, batch, "predict");
  return predict_sequence(*loaded.model, sequence, frame_size(loaded.config), loaded.stats, pairs_per_pass, batch);
}

template <typename T>
size_t planned_prediction_elements(const MagicVO<T>& model, size_t batch, size_t steps) {
  const ModelConfig& c = model.config();
  const Shape frames{batch, steps + 1, c.frame_channels, c.input_height, c.input_width};
  return element_count(frames) + model.planned_elements(frames, false);
}

std::vector<PassShape> prediction_pass_shapes(const std::vector<KittiSequence>& sequences, size_t window, size_t batch) {
  batch = std::max<size_t>(batch, 1);
  std::vector<PassShape> shapes;
  auto add = [&](PassShape shape) {
    if (std::find(shapes.begin(), shapes.end(), shape) == shapes.end()) shapes.push_back(shape);
  };
  for (const auto& s : sequences) {
    const size_t pairs = s.frames() - 1;
    if (pairs == 0) continue;
    const size_t steps = window == 0 ? pairs : std::min(window, pairs);
    const size_t windows = WindowSampler({s.frames()}, steps, steps, 0, false).windows_per_epoch();  // predict_sequence's
    add({std::min(batch, windows), steps});
    if (windows > batch && windows % batch) add({windows % batch, steps});
  }
  return shapes;
}

template <typename T>
void check_prediction_memory(MagicVO<T>& model, const std::vector<KittiSequence>& sequences, size_t window,
                             size_t batch, const std::string& what) {
  size_t most = 0;
  PassShape largest{};
  for (const PassShape& shape : prediction_pass_shapes(sequences, window, batch)) {
    const size_t planned = planned_prediction_elements(model, shape.windows, shape.steps);
    if (planned > most) most = planned, largest = shape;
  }
  const ModelConfig& c = model.config();
  model.context().check_allocation(most * sizeof(T), fmt::format("{}: a forward pass of {} window(s) of {} pairs at {}x{}",
                                                                 what, largest.windows, largest.steps, c.input_width,
                                                                 c.input_height));
}

template <typename T>
SequencePrediction predict_sequence(MagicVO<T>& model, const KittiSequence& sequence, const FrameSize& size,
                                    const NormalizationStats& stats, size_t window, size_t batch) {
  const size_t pairs = sequence.frames() - 1;
  if (pairs == 0) fail("predict: sequence {} has a single frame", sequence.id);
  const size_t steps = window == 0 ? pairs : std::min(window, pairs);
  auto split = std::make_shared<Split>(Split{"", {sequence}});
  LoaderOptions options;  // whole windows in order, each pair once; nothing cached
  options.batch = std::max<size_t>(batch, 1);
  options.steps = options.stride = steps;
  options.seed = 0, options.shuffle = false;
  options.prefetch = 2;
  WindowLoader loader(split, size, stats, options);
  Context& context = model.context();
  SequencePrediction prediction{sequence.id, std::vector<PoseVector>(pairs), {}};
  std::vector<bool> done(pairs, false);
  for (size_t b = 0; b < loader.batches_per_epoch(); ++b) {
    const Batch input = loader.next();
    const Shape shape = {input.window_count, steps + 1, kFrameChannels, size.height, size.width};
    const auto frames = Tensor<T>::from_host(context, shape, std::vector<T>(input.frames.begin(), input.frames.end()));
    const auto poses = model.forward(frames, Pass::evaluation()).download();
    for (size_t w = 0; w < input.window_count; ++w)
      for (size_t t = 0; t < steps; ++t) {
        const size_t pair = input.windows[w].start + t;
        if (done[pair]) continue;
        for (size_t k = 0; k < kPoseSize; ++k) prediction.relatives[pair][k] = poses[(w * steps + t) * kPoseSize + k];
        done[pair] = true;
      }
  }
  const Pose start = sequence.poses ? sequence.poses->front() : Pose::Identity();
  prediction.poses = compose_trajectory(prediction.relatives, start);
  return prediction;
}

MotionStatistics motion_statistics(const Split& split) {
  std::vector<PoseVector> motions;
  for (const auto& s : split.sequences) {
    if (!s.poses) fail("motion statistics: sequence {} has no ground truth", s.id);
    for (const auto& v : relative_vectors(*s.poses)) motions.push_back(v);
  }
  if (motions.empty()) fail("motion statistics: the split has no pair of frames");
  MotionStatistics out{{0, 0, 0, 0, 0, 0}, {0, 0, 0, 0, 0, 0}};
  for (const auto& v : motions)
    for (size_t k = 0; k < kPoseSize; ++k) out.mean[k] += v[k];
  for (auto& m : out.mean) m /= double(motions.size());
  for (const auto& v : motions)
    for (size_t k = 0; k < kPoseSize; ++k) out.std[k] += (v[k] - out.mean[k]) * (v[k] - out.mean[k]);
  for (auto& s : out.std) s = std::sqrt(s / double(motions.size()));
  return out;
}

template <typename T>
Evaluation evaluate_split(MagicVO<T>& model, const Split& split, const FrameSize& size,
                          const NormalizationStats& stats, size_t window, size_t batch, const PoseVector& mean,
                          double rotation_weight, Communicator* world, Alignment alignment) {
  Evaluation out;
  out.alignment = alignment;
  out.architecture = architecture_name(model.config());
  out.window = window;
  for (const auto& s : split.sequences)
    if (!s.poses) fail("evaluate: sequence {} has no ground truth (use `magicvo predict`)", s.id);
  // The predictions first: this rank's share of the sequences, then every rank's gathered.
  const size_t ranks = world ? size_t(world->size()) : 1, rank = world ? size_t(world->rank()) : 0;
  std::vector<SequencePrediction> predictions(split.sequences.size());
  std::vector<double> mine;
  for (size_t i = rank; i < split.sequences.size(); i += ranks) {
    predictions[i] = predict_sequence(model, split.sequences[i], size, stats, window, batch);
    for (const auto& v : predictions[i].relatives) mine.insert(mine.end(), v.begin(), v.end());
  }
  if (ranks > 1) {
    // The ranks' shares of sequences differ in length: a day's deadline, not the step's (a rank
    // that dies meanwhile is still reported by mpirun at once).
    const auto all = world->gather_all(mine.data(), mine.size() * sizeof(double), "gathering the validation",
                                       std::max(world->timeout(), 86400.0));
    std::vector<size_t> read(ranks, 0);
    for (size_t i = 0; i < split.sequences.size(); ++i) {
      const size_t owner = i % ranks;
      if (owner == rank) continue;
      const KittiSequence& s = split.sequences[i];
      SequencePrediction& p = predictions[i];
      p.id = s.id;
      p.relatives.resize(s.frames() - 1);
      const size_t bytes = p.relatives.size() * sizeof(PoseVector);
      if (read[owner] + bytes > all[owner].size())
        fail("gathering the validation: rank {} sent too few predictions", owner);
      std::memcpy(p.relatives.data(), all[owner].data() + read[owner], bytes);
      read[owner] += bytes;
      p.poses = compose_trajectory(p.relatives, s.poses ? s.poses->front() : Pose::Identity());
    }
  }
  std::vector<OdometryErrors> model_errors, zero_errors, mean_errors;
  double loss_sum = 0;
  size_t pair_count = 0;
  for (size_t i = 0; i < split.sequences.size(); ++i) {
    const KittiSequence& s = split.sequences[i];
    SequenceEvaluation e;
    e.id = s.id;
    e.ground_truth = *s.poses;
    e.prediction = std::move(predictions[i]);
    const size_t pairs = s.frames() - 1;
    try {
      e.model = evaluate_odometry(e.ground_truth, e.prediction.poses, alignment);
      e.zero_motion =
          evaluate_odometry(e.ground_truth, std::vector<Pose>(s.frames(), e.ground_truth.front()), alignment);
      e.mean_motion = evaluate_odometry(
          e.ground_truth, compose_trajectory(std::vector<PoseVector>(pairs, mean), e.ground_truth.front()), alignment);
    } catch (const Error& error) {
      fail("sequence {}: {}", s.id, error.what());
    }
    // The loss of eq. 5 by the kernel training uses, over the whole sequence.
    auto flat = [](const std::vector<PoseVector>& motions) {
      std::vector<T> values;
      for (const auto& v : motions) values.insert(values.end(), v.begin(), v.end());
      return values;
    };
    Context& context = model.context();
    const auto predicted = Tensor<T>::from_host(context, {pairs, kPoseSize}, flat(e.prediction.relatives));
    const auto truth = Tensor<T>::from_host(context, {pairs, kPoseSize}, flat(relative_vectors(e.ground_truth)));
    Tensor<T> unused_gradient(context, {pairs, kPoseSize});
    e.loss = pose_loss(predicted, truth, rotation_weight, unused_gradient);
    loss_sum += e.loss * double(pairs);
    pair_count += pairs;
    model_errors.push_back(e.model);
    zero_errors.push_back(e.zero_motion);
    mean_errors.push_back(e.mean_motion);
    out.sequences.push_back(std::move(e));
  }
  out.model = combine(model_errors);
  out.zero_motion = combine(zero_errors);
  out.mean_motion = combine(mean_errors);
  out.of_sequences = {mean_of_sequences(model_errors), mean_of_sequences(zero_errors), mean_of_sequences(mean_errors)};
  out.loss = loss_sum / double(std::max<size_t>(pair_count, 1));
  return out;
}

template size_t planned_prediction_elements<float>(const MagicVO<float>&, size_t, size_t);
template void check_prediction_memory<float>(MagicVO<float>&, const std::vector<KittiSequence>&, size_t, size_t,
                                             const std::string&);
template void check_prediction_memory<double>(MagicVO<double>&, const std::vector<KittiSequence>&, size_t, size_t,
                                              const std::string&);
template size_t planned_prediction_elements<double>(const MagicVO<double>&, size_t, size_t);
template SequencePrediction predict_sequence<float>(MagicVO<float>&, const KittiSequence&, const FrameSize&,
                                                   const NormalizationStats&, size_t, size_t);
template SequencePrediction predict_sequence<double>(MagicVO<double>&, const KittiSequence&, const FrameSize&,
                                                    const NormalizationStats&, size_t, size_t);
template Evaluation evaluate_split<float>(MagicVO<float>&, const Split&, const FrameSize&, const NormalizationStats&,
                                          size_t, size_t, const PoseVector&, double, Communicator*, Alignment);
template Evaluation evaluate_split<double>(MagicVO<double>&, const Split&, const FrameSize&, const NormalizationStats&,
                                           size_t, size_t, const PoseVector&, double, Communicator*, Alignment);

std::string format_table(const Evaluation& e) {
  std::string out = fmt::format("{:<8} | {:>9} {:>9} | {:>9} {:>9} | {:>9} {:>9} | {:>9}\n", "", e.architecture, "",
                                "zero", "motion", "mean", "motion", "");
  out += fmt::format("{:<8} | {:>9} {:>9} | {:>9} {:>9} | {:>9} {:>9} | {:>9}\n", "Seq.", "t(%)", "r(°/100m)", "t(%)",
                     "r(°/100m)", "t(%)", "r(°/100m)", "segments");
  auto row = [&](const std::string& name, const OdometryErrors& m, const OdometryErrors& z, const OdometryErrors& a) {
    auto rates = [](const OdometryErrors& e) {
      return fmt::format("{:>9} {:>9}", format_rate(e.t_rel_percent, e.segments, 2),
                         format_rate(e.r_rel_deg_per_100m, e.segments, 2));
    };
    out += fmt::format("{:<8} | {} | {} | {} | {:>9}\n", name, rates(m), rates(z), rates(a), m.segments);
  };
  for (const auto& s : e.sequences) row(s.id, s.model, s.zero_motion, s.mean_motion);
  row("mean", e.model, e.zero_motion, e.mean_motion);
  if (e.sequences.size() > 1) {
    row("mean/seq", e.of_sequences.model, e.of_sequences.zero_motion, e.of_sequences.mean_motion);
    out += "mean: over all segments of all sequences, as the KITTI devkit averages (a long sequence weighs more); "
           "mean/seq: the mean of the sequences' own figures\n";
  }
  if (e.alignment != Alignment::kNone)
    out += fmt::format("every trajectory aligned to its ground truth first: {} (kitti-odom-eval's)\n", name_of(e.alignment));
  if (e.model.segments == 0) out += "n/a: the sequences are shorter than 100 m, KITTI's shortest segment\n";
  return out;
}

std::string evaluation_json(const Evaluation& e) {
  nlohmann::json sequences = nlohmann::json::array();
  for (const auto& s : e.sequences)
    sequences.push_back({{"sequence", s.id},
                         {"model", nlohmann::json::parse(errors_json(s.model))},
                         {"zero_motion", nlohmann::json::parse(errors_json(s.zero_motion))},
                         {"mean_motion", nlohmann::json::parse(errors_json(s.mean_motion))},
                         {"loss", s.loss}});
  const nlohmann::json json = {{"sequences", sequences},
                               {"mean", {{"model", nlohmann::json::parse(errors_json(e.model))},
                                         {"zero_motion", nlohmann::json::parse(errors_json(e.zero_motion))},
                                         {"mean_motion", nlohmann::json::parse(errors_json(e.mean_motion))}}},
                               {"mean_of_sequences",
                                {{"model", nlohmann::json::parse(errors_json(e.of_sequences.model))},
                                 {"zero_motion", nlohmann::json::parse(errors_json(e.of_sequences.zero_motion))},
                                 {"mean_motion", nlohmann::json::parse(errors_json(e.of_sequences.mean_motion))}}},
                               {"alignment", name_of(e.alignment)},
                               {"loss", e.loss},
                               {"inference_window", e.window}};
  return json.dump(2);
}

namespace {

// Mean and sample standard deviation of the defined values (n - 1; none from one value).
struct Spread {
  double mean = 0, deviation = 0;
  size_t count = 0;
};
Spread spread_of(const std::vector<std::optional<double>>& values) {
  Spread out;
  for (const auto& v : values)
    if (v) out.mean += *v, ++out.count;
  if (out.count == 0) return out;
  out.mean /= double(out.count);
  for (const auto& v : values)
    if (v) out.deviation += (*v - out.mean) * (*v - out.mean);
  out.deviation = out.count > 1 ? std::sqrt(out.deviation / double(out.count - 1)) : 0;
  return out;
}

// The rows of a summary: each sequence, then both means; each row's model errors per evaluation.
std::vector<std::pair<std::string, std::vector<const OdometryErrors*>>> summary_rows(
    const std::vector<Evaluation>& evaluations) {
  std::vector<std::pair<std::string, std::vector<const OdometryErrors*>>> rows;
  const Evaluation& first = evaluations.front();
  for (size_t s = 0; s < first.sequences.size(); ++s) {
    rows.push_back({first.sequences[s].id, {}});
    for (const auto& e : evaluations) {
      if (e.sequences.size() != first.sequences.size() || e.sequences[s].id != first.sequences[s].id)
        fail("summary: the evaluations are not of the same sequences");
      rows.back().second.push_back(&e.sequences[s].model);
    }
  }
  rows.push_back({"mean", {}});
  for (const auto& e : evaluations) rows.back().second.push_back(&e.model);
  if (first.sequences.size() > 1) {
    rows.push_back({"mean/seq", {}});
    for (const auto& e : evaluations) rows.back().second.push_back(&e.of_sequences.model);
  }
  return rows;
}

using Figure = std::optional<double> (*)(const OdometryErrors&);
const std::pair<const char*, Figure> kSummaryFigures[] = {
    {"t_rel_percent", [](const OdometryErrors& e) { return e.segments ? std::optional<double>(e.t_rel_percent) : std::nullopt; }},
    {"r_rel_deg_per_100m",
     [](const OdometryErrors& e) { return e.segments ? std::optional<double>(e.r_rel_deg_per_100m) : std::nullopt; }},
    {"ate_m", [](const OdometryErrors& e) { return std::optional<double>(e.ate_m); }}};

std::vector<std::optional<double>> figures(const std::vector<const OdometryErrors*>& row, Figure figure) {
  std::vector<std::optional<double>> values;
  for (const auto* e : row) values.push_back(figure(*e));
  return values;
}

}  // namespace

std::string format_summary(const std::vector<std::string>& names, const std::vector<Evaluation>& evaluations) {
  if (evaluations.empty()) return "";
  std::string out = fmt::format("{} over {} checkpoints ({}): mean ± sample standard deviation, then each's\n",
                                evaluations.front().architecture, evaluations.size(), fmt::join(names, ", "));
  out += fmt::format("{:<8} | {:>16} | {:>16} | {:>16} | {}\n", "Seq.", "t(%)", "r(°/100m)", "ATE (m)", "t(%) of each");
  for (const auto& [name, row] : summary_rows(evaluations)) {
    std::string cells;
    for (const auto& [key, figure] : kSummaryFigures) {
      const Spread s = spread_of(figures(row, figure));
      cells += fmt::format("{:>16} | ", s.count == 0 ? std::string("n/a")
                                                     : fmt::format("{:.2f} ± {:.2f}", s.mean, s.deviation));
    }
    std::vector<std::string> each;
    for (const auto& v : figures(row, kSummaryFigures[0].second)) each.push_back(v ? fmt::format("{:.2f}", *v) : "n/a");
    out += fmt::format("{:<8} | {}{}\n", name, cells, fmt::join(each, " "));
  }
  return out;
}

std::string summary_json(const std::vector<std::string>& names, const std::vector<std::string>& checkpoints,
                         const std::vector<Evaluation>& evaluations) {
  nlohmann::json rows = nlohmann::json::array();
  for (const auto& [name, row] : summary_rows(evaluations)) {
    nlohmann::json entry = {{"sequence", name}};
    for (const auto& [key, figure] : kSummaryFigures) {
      const auto values = figures(row, figure);
      const Spread s = spread_of(values);
      nlohmann::json each = nlohmann::json::array();
      for (const auto& v : values) each.push_back(v ? nlohmann::json(*v) : nlohmann::json(nullptr));
      entry[key] = {{"mean", s.count ? nlohmann::json(s.mean) : nlohmann::json(nullptr)},
                    {"std", s.count > 1 ? nlohmann::json(s.deviation) : nlohmann::json(nullptr)},
                    {"each", each}};
    }
    rows.push_back(entry);
  }
  return nlohmann::json{{"runs", names}, {"checkpoints", checkpoints}, {"rows", rows},
                        {"alignment", name_of(evaluations.front().alignment)}}
      .dump(2);
}

void write_trajectory_plot(const std::string& path, const std::vector<Pose>& poses, const std::string& title) {
  Series predicted{"MagicVO", {}, {}, {40, 60, 220}};
  for (const auto& p : poses) predicted.x.push_back(p(0, 3)), predicted.y.push_back(p(2, 3));
  PlotOptions trajectory;
  trajectory.title = title;
  trajectory.x_label = "x (m)";
  trajectory.y_label = "z (m)";
  trajectory.equal_axes = true;
  trajectory.mark_start = true;
  write_plot(path, {predicted}, trajectory);
}

void write_evaluation(const Evaluation& e, const Split& split, const std::string& folder, PoseFormat format) {
  make_folders(folder, "eval's output folder");
  for (size_t i = 0; i < e.sequences.size(); ++i) {
    const SequenceEvaluation& s = e.sequences[i];
    if (i >= split.sequences.size() || split.sequences[i].id != s.id)
      fail("writing the evaluation: sequence {} is not the split's sequence {}", s.id, i);
    const std::vector<double>& times = split.sequences[i].times;
    write_trajectory((fs::path(folder) / (s.id + ".txt")).string(), s.prediction.poses, times, format);
    if (format == PoseFormat::kTum) write_tum_file((fs::path(folder) / (s.id + "_gt.txt")).string(), s.ground_truth, times);
    Series truth{"ground truth", {}, {}, {40, 40, 40}}, predicted{e.architecture, {}, {}, {40, 60, 220}};
    for (const auto& p : s.ground_truth) truth.x.push_back(p(0, 3)), truth.y.push_back(p(2, 3));
    for (const auto& p : s.prediction.poses) predicted.x.push_back(p(0, 3)), predicted.y.push_back(p(2, 3));
    PlotOptions trajectory;
    trajectory.title = fmt::format("sequence {}: t_rel {} %, r_rel {} deg/100 m{}", s.id,
                                   format_rate(s.model.t_rel_percent, s.model.segments, 2),
                                   format_rate(s.model.r_rel_deg_per_100m, s.model.segments, 2),
                                   e.alignment == Alignment::kNone ? "" : fmt::format(" ({})", name_of(e.alignment)));
    trajectory.x_label = "x (m)";
    trajectory.y_label = "z (m)";
    trajectory.equal_axes = true;
    trajectory.mark_start = true;
    write_plot((fs::path(folder) / (s.id + "_trajectory.png")).string(), {truth, predicted}, trajectory);
    Series model_t{e.architecture + " t (%)", {}, {}, {40, 60, 220}, true}, zero_t{"zero motion t (%)", {}, {}, {150, 150, 150}, true},
        mean_t{"mean motion t (%)", {}, {}, {60, 160, 60}, true};
    for (const auto& p : s.model.per_length) model_t.x.push_back(p.length), model_t.y.push_back(p.t_percent);
    for (const auto& p : s.zero_motion.per_length) zero_t.x.push_back(p.length), zero_t.y.push_back(p.t_percent);
    for (const auto& p : s.mean_motion.per_length) mean_t.x.push_back(p.length), mean_t.y.push_back(p.t_percent);
    PlotOptions errors;
    errors.title = fmt::format("sequence {}: translation error against segment length", s.id);
    errors.x_label = "segment length (m)";
    errors.y_label = "t (%)";
    write_plot((fs::path(folder) / (s.id + "_errors.png")).string(), {model_t, zero_t, mean_t}, errors);
  }
  write_file((fs::path(folder) / "results.json").string(), evaluation_json(e) + "\n", "results");
}

}  // namespace magicvo
