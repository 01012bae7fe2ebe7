#include "trainers/checkpoint.hpp"


#include <algorithm>
#include <cmath>
#include <cstdlib>
#include <filesystem>

#include "core/error.hpp"
#include "io/output_file.hpp"
#include "io/state_io.hpp"

namespace magicvo {

namespace fs = std::filesystem;

namespace {

// A counter of the checkpoint (step, epoch, stream offset): a whole number up to 2^53, which every
// count a run can reach stays below, so a damaged or hand-edited value is refused by name.
template <typename T>
uint64_t scalar(const Hdf5File& file, const std::string& dataset) {
  const uint64_t value = file.read_exactly<T>(dataset, {1})[0];
  if (value > (uint64_t(1) << 53) && dataset != "/rng/seed")
    fail_as<CheckpointError>("checkpoint {}: {} = {} is beyond any run's count (at most 2^53)", file.path(), dataset, value);
  return value;
}

template <typename T>
void write_checkpoint_file(Hdf5File& file, MagicVO<T>& model, Optimizer<T>* optimizer, const TrainingState& state) {
  file.write<int64_t>("/format_version", {1}, {kCheckpointVersion});
  save_state(file, "/model", model.state());
  if (optimizer) {
    file.write_string("/optimizer/type", optimizer->type());
    file.write<uint64_t>("/optimizer/steps", {1}, {optimizer->steps()});
    for (const auto& s : optimizer->state()) write_tensor(file, "/optimizer/state/" + s.name, *s.tensor);
  }
  file.write<uint64_t>("/rng/seed", {1}, {state.rng.seed});
  file.write<uint64_t>("/rng/offset", {1}, {state.rng.offset});
  file.write<uint64_t>("/loader/epoch", {1}, {state.loader_epoch});
  file.write<uint64_t>("/loader/window", {1}, {state.loader_window});
  file.write<uint64_t>("/train/epoch", {1}, {state.epoch});
  file.write<uint64_t>("/train/step", {1}, {state.step});
  file.write<double>("/train/best_score", {1}, {state.best_score});
  for (const auto& constant : model.constants())
    file.write<double>("/model/" + constant.name, {constant.values.size()}, constant.values);
  file.write<uint64_t>("/normalization/frames", {1}, {state.stats_frames});
  if (state.motion_mean && state.motion_std) {
    file.write<double>("/motion/mean", {kPoseSize}, {state.motion_mean->begin(), state.motion_mean->end()});
    file.write<double>("/motion/std", {kPoseSize}, {state.motion_std->begin(), state.motion_std->end()});
  }
  file.write_string("/config", state.config_text);
}

// The bytes a checkpoint takes, at most (the memory HDF5 reserves for it): its tensors, HDF5's metadata (an object header and a group
// entry per dataset, well under 2 KiB each: 86 KB in all for the tiny test model's 42 tensors and
// 20 small datasets), and the configuration's text.
template <typename T>
uintmax_t checkpoint_bytes(MagicVO<T>& model, Optimizer<T>* optimizer, const TrainingState& state) {
  uintmax_t elements = 0, datasets = 20;
  for (const auto& s : model.state()) elements += s.value->numel(), ++datasets;
  if (optimizer)
    for (const auto& s : optimizer->state()) elements += s.tensor->numel(), ++datasets;
  return elements * sizeof(T) + datasets * 2048 + state.config_text.size() + (uintmax_t(1) << 16);
}

// The file's format: 1 or 2 (kCheckpointVersion).
int64_t read_checkpoint_format(const Hdf5File& file, const std::string& path) {
  if (!file.exists("/format_version")) fail_as<CheckpointError>("checkpoint {}: not a MagicVO-CL checkpoint (no /format_version)", path);
  const int64_t version = file.read_exactly<int64_t>("/format_version", {1})[0];
  if (version != 1 && version != kCheckpointVersion)
    fail_as<CheckpointError>("checkpoint {}: format version {}, this build reads versions 1 and {}", path, version, kCheckpointVersion);
  return version;
}

// The model's constants in the file, checked, in MagicVO::constants' order: format 2 keeps them in
// /model, format 1 beside it (without the pose's, in its first files: the identity, 0 and 1).
std::vector<ModelConstant> read_model_constants(const Hdf5File& file, const std::string& path, int64_t version) {
  struct Pair {
    const char *mean, *std, *v1_mean, *v1_std, *element;
    size_t size;
    bool optional_in_v1;
  };
  const Pair pairs[] = {{"input_mean", "input_std", "/normalization/mean", "/normalization/std", "channel", kFrameChannels, false},
                        {"pose_mean", "pose_std", "/normalization/pose_mean", "/normalization/pose_std", "component", kPoseSize, true}};
  std::vector<ModelConstant> constants;
  for (const Pair& p : pairs) {
    const std::string mean_set = version == 1 ? p.v1_mean : std::string("/model/") + p.mean;
    const std::string std_set = version == 1 ? p.v1_std : std::string("/model/") + p.std;
    std::vector<double> mean(p.size, 0.0), deviation(p.size, 1.0);
    if (!(version == 1 && p.optional_in_v1 && !file.exists(mean_set))) {
      mean = file.read_exactly<double>(mean_set, {p.size});
      deviation = file.read_exactly<double>(std_set, {p.size});
    }
    for (size_t k = 0; k < p.size; ++k)
      if (!std::isfinite(mean[k]) || !std::isfinite(deviation[k]) || !(deviation[k] > 0))
        fail_as<CheckpointError>("checkpoint {}: {}, {} of {} {} are {} and {}: they must be finite, the deviation positive", path,
             mean_set, std_set, p.element, k, mean[k], deviation[k]);
    constants.push_back({p.mean, mean});
    constants.push_back({p.std, deviation});
  }
  return constants;
}

}  // namespace

NormalizationStats input_normalization(const std::vector<ModelConstant>& constants, uint64_t frames) {
  NormalizationStats stats;
  for (const auto& c : constants) {
    if (c.name == "input_mean") std::copy(c.values.begin(), c.values.end(), stats.mean.begin());
    if (c.name == "input_std") std::copy(c.values.begin(), c.values.end(), stats.std.begin());
  }
  stats.frames = frames;
  return stats;
}

template <typename T>
void save_checkpoint(const std::string& path, MagicVO<T>& model, Optimizer<T>* optimizer, const TrainingState& state) {
  const fs::path target(path);
  const fs::path folder = target.has_parent_path() ? target.parent_path() : fs::path(".");
  // The file is built in memory (HDF5 never writes to the disk itself), then written through the
  // checked output path: to a temporary of this process, synced, renamed over the target. A
  // failure anywhere (HDF5, OpenCL, memory, a disk that fills up) leaves no partial file and the
  // previous checkpoint as it was.
  std::vector<unsigned char> image;
  try {
    Hdf5File file(path, Hdf5File::Mode::kCreate, checkpoint_bytes(model, optimizer, state));
    write_checkpoint_file(file, model, optimizer, state);
    image = file.take_image();
  } catch (const std::exception& error) {
    fail_as<CheckpointError>("{}; checkpoint {} not written, the previous one is unchanged", error.what(), path);
  }
  make_folders(folder.string(), "checkpoint " + path + ": its folder");
  std::error_code space_error;
  const fs::space_info space = fs::space(folder, space_error);
  if (!space_error && space.available < image.size())  // said before a byte is written
    fail_as<CheckpointError>("checkpoint {}: not written: {:.1f} MiB free on the file system of {}, the checkpoint takes {:.1f} MiB; "
         "the previous checkpoint is unchanged",
         path, double(space.available) / (1 << 20), folder.string(), double(image.size()) / (1 << 20));
  OutputFile out(path, "checkpoint");
  out.write(image.data(), image.size());
  // Keep the previous checkpoint: a hard link to it survives the rename.
  const std::string previous = (folder / (target.stem().string() + ".prev" + target.extension().string())).string();
  out.commit([&] {
    if (!fs::exists(target)) return;
    fs::remove(previous);
    fs::create_hard_link(target, previous);
  });
}

TrainingState read_checkpoint_state(const std::string& path) {
  return as_error_kind<CheckpointError>([&] {  // HDF5's readers raise plain errors
    const Hdf5File file(path, Hdf5File::Mode::kRead);
    const int64_t version = read_checkpoint_format(file, path);
    TrainingState state;
    state.rng.seed = scalar<uint64_t>(file, "/rng/seed");
    state.rng.offset = scalar<uint64_t>(file, "/rng/offset");
    state.loader_epoch = scalar<uint64_t>(file, "/loader/epoch");
    state.loader_window = scalar<uint64_t>(file, "/loader/window");
    state.epoch = scalar<uint64_t>(file, "/train/epoch");
    state.step = scalar<uint64_t>(file, "/train/step");
    state.best_score = file.read_exactly<double>("/train/best_score", {1})[0];
    state.model_constants = read_model_constants(file, path, version);  // checked before anything is built from the file
    state.stats_frames = scalar<uint64_t>(file, "/normalization/frames");
    if (file.exists("/motion/mean")) {
      const auto motion_mean = file.read_exactly<double>("/motion/mean", {kPoseSize});
      const auto motion_std = file.read_exactly<double>("/motion/std", {kPoseSize});
      for (size_t k = 0; k < kPoseSize; ++k)
        if (!std::isfinite(motion_mean[k]) || !std::isfinite(motion_std[k]) || motion_std[k] < 0)
          fail_as<CheckpointError>("checkpoint {}: /motion/mean, /motion/std of component {} are {} and {}: they must be finite, the "
               "deviation not negative",
               path, k, motion_mean[k], motion_std[k]);
      state.motion_mean.emplace(), state.motion_std.emplace();
      std::copy(motion_mean.begin(), motion_mean.end(), state.motion_mean->begin());
      std::copy(motion_std.begin(), motion_std.end(), state.motion_std->begin());
    }
    state.config_text = file.read_string("/config");
    return state;
  });
}

template <typename T>
TrainingState load_checkpoint(const std::string& path, MagicVO<T>& model, Optimizer<T>* optimizer) {
  return as_error_kind<CheckpointError>([&] {  // HDF5's readers raise plain errors
    TrainingState state = read_checkpoint_state(path);
    const Hdf5File file(path, Hdf5File::Mode::kRead);
    const int64_t version = read_checkpoint_format(file, path);
    std::vector<std::string> constant_names;
    for (const auto& constant : model.constants()) constant_names.push_back(constant.name);
    load_state(file, "/model", model.state(), /*strict=*/true, version == 1 ? std::vector<std::string>{} : constant_names);
    model.set_constants(state.model_constants);
    if (optimizer) {
      if (!file.exists("/optimizer/type")) fail_as<CheckpointError>("checkpoint {}: no optimizer state to resume from", path);
      const std::string type = file.read_string("/optimizer/type");
      if (type != optimizer->type())
        fail_as<CheckpointError>("checkpoint {}: written by optimizer '{}', the configuration asks for '{}'", path, type, optimizer->type());
      std::string problems;
      for (const auto& s : optimizer->state()) {
        const std::string dataset = "/optimizer/state/" + s.name;
        if (!file.exists(dataset))
          problems += "\n  missing: " + dataset;
        else if (file.shape_of(dataset) != s.tensor->shape())
          problems += fmt::format("\n  wrong shape: {} is {}, expected {}", dataset, shape_string(file.shape_of(dataset)),
                                  shape_string(s.tensor->shape()));
      }
      if (!problems.empty()) fail_as<CheckpointError>("checkpoint {}: optimizer state does not match:{}", path, problems);
      for (const auto& s : optimizer->state()) {
        // Adagrad's sums and Adam's second moments are sums of squares: a negative one would give NaN
        // steps later (a square root of it), far from this file.
        const bool squares = s.name.size() >= 4 && (s.name.compare(s.name.size() - 4, 4, "/sum") == 0 ||
                                                    s.name.find("/exp_avg_sq") != std::string::npos);
        read_tensor(file, "/optimizer/state/" + s.name, *s.tensor, squares ? Values::kNonNegative : Values::kFinite);
      }
      optimizer->set_steps(scalar<uint64_t>(file, "/optimizer/steps"));
    }
    return state;
  });
}

template void save_checkpoint<float>(const std::string&, MagicVO<float>&, Optimizer<float>*, const TrainingState&);
template void save_checkpoint<double>(const std::string&, MagicVO<double>&, Optimizer<double>*, const TrainingState&);
template TrainingState load_checkpoint<float>(const std::string&, MagicVO<float>&, Optimizer<float>*);
template TrainingState load_checkpoint<double>(const std::string&, MagicVO<double>&, Optimizer<double>*);

}  // namespace magicvo
