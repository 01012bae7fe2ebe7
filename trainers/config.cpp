#include "trainers/config.hpp"

#include <yaml-cpp/yaml.h>

#include <algorithm>
#include <cerrno>
#include <charconv>
#include <cmath>
#include <cstdlib>
#include <fstream>
#include <map>
#include <set>
#include <sstream>

#include "blas/gemm.hpp"
#include "core/error.hpp"
#include "datasets/kitti.hpp"
#include "datasets/preprocess.hpp"
#include "io/input_file.hpp"

namespace magicvo {

namespace {

// "file:line" of a node, for messages (yaml-cpp counts lines from 0).
std::string where(const std::string& source, const YAML::Node& node) {
  const YAML::Mark mark = node.Mark();
  return mark.is_null() ? source : fmt::format("{}:{}", source, mark.line + 1);
}

// A mapping's keys, each once: a key written twice is an error naming both lines (a YAML reader
// would silently keep one of the two values).
std::map<std::string, YAML::Node> keys_of(const YAML::Node& map, const std::string& source, const std::string& name) {
  std::map<std::string, YAML::Node> keys;
  for (auto it = map.begin(); it != map.end(); ++it) {
    if (!it->first.IsScalar()) fail("config {}: a key of '{}' is not a name", where(source, it->first), name);
    const std::string key = it->first.Scalar();
    const auto [previous, fresh] = keys.emplace(key, it->second);
    if (!fresh)
      fail("config {}: '{}{}' is given twice (first at line {})", where(source, it->first),
           name.empty() ? "" : name + ".", key, previous->second.Mark().line + 1);
  }
  return keys;
}

// Reads the keys of one section, remembering which were used; finish() rejects the rest. Numbers
// are parsed from the text exactly as written: a whole-number key takes digits only, checked
// against its range before any conversion, so nothing wraps or rounds.
class Section {
 public:
  Section(const YAML::Node& root, const std::string& source, std::string name)
      : source_(source), name_(std::move(name)) {
    if (!root.IsMap() || !root[name_]) return;  // the section is absent: every key takes its default
    node_ = root[name_];
    if (node_.IsNull())  // `model:` with nothing under it: its keys' defaults are not what was meant
      fail("config {}: section '{}' is empty: give its keys, or remove the line", where(source_, node_), name_);
    if (!node_.IsMap()) fail("config {}: '{}' must be a mapping of keys to values", where(source_, node_), name_);
    keys_ = keys_of(node_, source_, name_);
  }

  double number(const char* key, double fallback, double low = -INFINITY, double high = INFINITY) {
    const YAML::Node value = get(key);
    if (!value) return fallback;
    const std::string text = scalar(value, key, "a number");
    char* end = nullptr;
    errno = 0;
    const double number = std::strtod(text.c_str(), &end);
    if (text.empty() || end != text.c_str() + text.size() || errno == ERANGE || !std::isfinite(number))
      fail("config {}: {}.{} must be a number, got '{}'", where(source_, value), name_, key, text);
    if (!(number >= low && number <= high))
      fail("config {}: {}.{} = {} is outside [{}, {}]", where(source_, value), name_, key, text, low, high);
    return number;
  }

  uint64_t count(const char* key, uint64_t fallback, uint64_t low = 0, uint64_t high = uint64_t(1) << 53) {
    const YAML::Node value = get(key);
    if (!value) return fallback;
    const std::string text = scalar(value, key, "a whole number");
    uint64_t number = 0;
    const auto [end, error] = std::from_chars(text.data(), text.data() + text.size(), number);
    if (text.empty() || error == std::errc::invalid_argument || end != text.data() + text.size()) {
      char* stop = nullptr;
      const double as_real = std::strtod(text.c_str(), &stop);
      const bool numeric = !text.empty() && stop == text.c_str() + text.size();
      fail("config {}: {}.{} must be a whole number written in digits, got '{}'{}", where(source_, value), name_, key,
           text, numeric && as_real != std::floor(as_real) ? "" : numeric ? " (no exponent or decimal point)" : "");
    }
    if (error == std::errc::result_out_of_range || number < low || number > high)
      fail("config {}: {}.{} = {} is outside [{}, {}]", where(source_, value), name_, key, text, low, high);
    return number;
  }

  bool flag(const char* key, bool fallback) {
    const YAML::Node value = get(key);
    if (!value) return fallback;
    const std::string text = scalar(value, key, "true or false");
    if (text == "true" || text == "True" || text == "1") return true;
    if (text == "false" || text == "False" || text == "0") return false;
    fail("config {}: {}.{} must be true or false (or 1 or 0), got '{}'", where(source_, value), name_, key, text);
  }

  std::string text(const char* key, const std::string& fallback, const std::set<std::string>& allowed = {}) {
    const YAML::Node value = get(key);
    if (!value) return fallback;
    const std::string text = scalar(value, key, "text");
    if (!allowed.empty() && !allowed.count(text)) {
      std::string options;
      for (const auto& a : allowed) options += (options.empty() ? "" : ", ") + a;
      fail("config {}: {}.{} = '{}' is not one of: {}", where(source_, value), name_, key, text, options);
    }
    return text;
  }

  // One of an option's names (core/enum_names.hpp): the enum, else an error listing the names.
  template <typename E>
  E choice(const char* key, E fallback) {
    const YAML::Node value = get(key);
    if (!value) return fallback;
    const std::string text = scalar(value, key, "text");
    if (const auto chosen = enum_from_name<E>(text)) return *chosen;
    fail("config {}: {}.{} = '{}' is not one of: {}", where(source_, value), name_, key, text, enum_choices<E>());
  }

  // A list of names: a YAML sequence ([00, 02, 04]) or one text ("00 02 04", "00-10"); returned
  // as the text form that parse_sequence_list reads.
  std::string names(const char* key, const std::string& fallback) {
    const YAML::Node value = get(key);
    if (!value) return fallback;
    if (!value.IsSequence()) return scalar(value, key, "a list of sequences");
    std::string joined;
    for (const auto& item : value) {
      if (!item.IsScalar()) fail("config {}: {}.{} must list sequence names", where(source_, item), name_, key);
      joined += (joined.empty() ? "" : " ") + item.Scalar();
    }
    return joined;
  }

  void finish() const {
    for (const auto& [key, value] : keys_)
      if (!used_.count(key)) {
        std::string known;
        for (const auto& k : used_) known += (known.empty() ? "" : ", ") + k;
        fail("config {}: unknown key '{}.{}' (this section reads: {})", where(source_, value), name_, key, known);
      }
  }

 private:
  YAML::Node get(const char* key) {
    used_.insert(key);
    const auto found = keys_.find(key);
    if (found == keys_.end()) return YAML::Node(YAML::NodeType::Undefined);
    // `batch:` or `batch: ~` would take the default: say so instead.
    if (found->second.IsNull())
      fail("config {}: {}.{} has no value (give one, or remove the key to take the default)",
           where(source_, found->second), name_, key);
    return found->second;
  }
  std::string scalar(const YAML::Node& value, const char* key, const char* kind) const {
    if (!value.IsScalar()) fail("config {}: {}.{} must be {}", where(source_, value), name_, key, kind);
    return value.Scalar();
  }
  YAML::Node node_;
  const std::string& source_;
  std::string name_;
  std::map<std::string, YAML::Node> keys_;
  std::set<std::string> used_;
};

// model: the network's sizes and initialisation, and the seed.
void read_model(const YAML::Node& root, const std::string& source, Config& config) {
  Section model(root, source, "model");
  ModelConfig& m = config.model;
  m.frame_channels = model.count("frame_channels", m.frame_channels, kFrameChannels, kFrameChannels);  // RGB frames
  m.input_height = model.count("input_height", m.input_height, 1, 16384);
  m.input_width = model.count("input_width", m.input_width, 1, 16384);
  m.encoder.width_multiplier = model.number("encoder_width", m.encoder.width_multiplier, 1e-6);
  m.encoder.conv6_1 = model.flag("encoder_conv6_1", m.encoder.conv6_1);
  m.encoder.final_activation = model.flag("encoder_final_activation", m.encoder.final_activation);
  m.encoder.batch_norm = model.flag("encoder_batch_norm", m.encoder.batch_norm);
  m.encoder.init = model.choice("encoder_init", m.encoder.init);
  m.lstm_hidden = model.count("lstm_hidden", m.lstm_hidden, 1, 1 << 20);
  m.lstm_layers = model.count("lstm_layers", m.lstm_layers, 1, 1024);
  m.lstm_bidirectional = model.flag("lstm_bidirectional", m.lstm_bidirectional);
  m.lstm_dropout = model.number("lstm_dropout", m.lstm_dropout, 0.0, 0.999);
  m.head_dropout = model.number("head_dropout", m.head_dropout, 0.0, 0.999);
  m.head_hidden = model.count("head_hidden", m.head_hidden, 0, 1 << 20);
  m.standardize_pose = model.flag("standardize_pose", m.standardize_pose);
  config.seed = model.count("seed", config.seed, 0, UINT64_MAX);
  model.finish();
}

// data: where the sequences are and how they are cut into windows.
void read_data(const YAML::Node& root, const std::string& source, Config& config) {
  Section data(root, source, "data");
  DataConfig& d = config.data;
  d.root = data.text("root", d.root);
  d.camera = data.text("camera", d.camera, {"image_0", "image_1", "image_2", "image_3"});
  d.train = data.names("train", d.train);
  d.validate = data.names("validate", d.validate);
  d.test = data.names("test", d.test);
  d.steps = data.count("steps", d.steps, 1, 1 << 20);
  d.stride = data.count("stride", d.stride, 1, 1 << 20);
  d.batch = data.count("batch", d.batch, 1, 1 << 20);
  d.shuffle = data.flag("shuffle", d.shuffle);
  d.prefetch = data.count("prefetch", d.prefetch, 0, 1024);
  d.cache_frames = data.flag("cache_frames", d.cache_frames);
  d.stats_every = data.count("stats_every", d.stats_every, 1, 1 << 30);
  d.mirror = data.number("mirror", d.mirror, 0, 1);
  data.finish();
}

// train: the run's length, checkpoints, validation and pretrained weights.
void read_train(const YAML::Node& root, const std::string& source, Config& config) {
  Section train(root, source, "train");
  TrainConfig& t = config.train;
  t.epochs = train.count("epochs", t.epochs, 1, 1 << 30);
  t.max_steps = train.count("max_steps", t.max_steps);
  t.time_budget_minutes = train.number("time_budget_minutes", t.time_budget_minutes, 0.0);
  t.checkpoint_every = train.count("checkpoint_every", t.checkpoint_every, 1);
  t.validate = train.flag("validate", t.validate);
  t.inference_window = train.count("inference_window", t.inference_window, 0, 1 << 20);
  t.pretrained = train.text("pretrained", t.pretrained);
  t.freeze_encoder = train.flag("freeze_encoder", t.freeze_encoder);
  t.precision = train.choice("precision", t.precision);
  train.finish();
}

// optimizer: the update rule and its schedule.
void read_optimizer(const YAML::Node& root, const std::string& source, Config& config) {
  Section optimizer(root, source, "optimizer");
  OptimizerConfig& o = config.optimizer;
  o.type = optimizer.choice("type", o.type);
  o.learning_rate = optimizer.number("learning_rate", o.learning_rate, 1e-12);
  o.weight_decay = optimizer.number("weight_decay", o.weight_decay, 0.0);
  o.lr_decay = optimizer.number("lr_decay", o.lr_decay, 0.0);
  o.schedule = optimizer.choice("schedule", o.schedule);
  o.warmup_steps = optimizer.count("warmup_steps", o.warmup_steps, 0, uint64_t(1) << 40);
  o.final_fraction = optimizer.number("final_fraction", o.final_fraction, 0.0, 1.0);
  o.initial_accumulator = optimizer.number("initial_accumulator", o.initial_accumulator, 0.0);
  o.adagrad_eps = optimizer.number("adagrad_eps", o.adagrad_eps, 0.0);
  o.beta1 = optimizer.number("beta1", o.beta1, 0.0, 0.999999);
  o.beta2 = optimizer.number("beta2", o.beta2, 0.0, 0.999999);
  o.adam_eps = optimizer.number("adam_eps", o.adam_eps, 0.0);
  o.momentum = optimizer.number("momentum", o.momentum, 0.0, 0.999999);
  optimizer.finish();
}

// loss: the rotation's weight (eq. 5).
void read_loss(const YAML::Node& root, const std::string& source, Config& config) {
  Section loss(root, source, "loss");
  config.loss.rotation_weight = loss.number("rotation_weight", config.loss.rotation_weight, 0.0);
  loss.finish();
}

// clip: and gemm:, a key or two each.
void read_clip_and_gemm(const YAML::Node& root, const std::string& source, Config& config) {
  Section clip(root, source, "clip");
  config.clip.max_norm = clip.number("max_norm", config.clip.max_norm, 0.0);
  config.clip.scope = clip.choice("scope", config.clip.scope);
  clip.finish();

  Section gemm(root, source, "gemm");
  config.gemm_backend = gemm.choice("backend", config.gemm_backend);
  gemm.finish();
}

// distributed: how ranks exchange gradients and watch each other.
void read_distributed(const YAML::Node& root, const std::string& source, Config& config) {
  Section distributed(root, source, "distributed");
  DistributedConfig& dc = config.distributed;
  dc.bucket_mb = distributed.number("bucket_mb", dc.bucket_mb, 0.001, 1 << 20);
  dc.overlap = distributed.flag("overlap", dc.overlap);
  dc.check_every = distributed.count("check_every", dc.check_every, 0);
  dc.timeout_seconds = distributed.number("timeout_seconds", dc.timeout_seconds, 1.0);
  dc.devices = distributed.text("devices", dc.devices);
  distributed.finish();
}

}  // namespace

Config parse_config(const std::string& text, const std::string& source) {
  std::vector<YAML::Node> documents;
  try {
    documents = YAML::LoadAll(text);
  } catch (const YAML::Exception& error) {
    fail("config {}:{}:{}: not valid YAML: {}", source, error.mark.line + 1, error.mark.column + 1, error.msg);
  }
  // A reader of the first document alone would drop the rest without a word.
  if (documents.size() > 1)
    fail("config {}: {} YAML documents (a second begins at line {}); a config is one document", source,
         documents.size(), documents[1].Mark().line + 1);
  const YAML::Node root = documents.empty() ? YAML::Node() : documents.front();
  // An empty file, comments only or a bare `---` would otherwise train the paper-size model.
  if (root.IsNull() || (root.IsMap() && root.size() == 0))
    fail("config {}: no settings in it (empty, or comments only); start from one of configs/*.yaml", source);
  if (!root.IsMap()) fail("config {}: the file must be a mapping of sections (model:, data:, ...)", source);
  const std::set<std::string> sections = {"model", "data", "train", "loss", "optimizer", "clip", "gemm", "distributed"};
  for (const auto& [name, node] : keys_of(root, source, ""))
    if (!sections.count(name))
      fail("config {}: unknown section '{}' (known: clip, data, distributed, gemm, loss, model, optimizer, train)", where(source, node),
             name);

  Config config;
  config.source = source;
  config.text = text;
  read_model(root, source, config);
  read_data(root, source, config);
  read_train(root, source, config);
  read_loss(root, source, config);
  read_optimizer(root, source, config);
  read_clip_and_gemm(root, source, config);
  read_distributed(root, source, config);
  return config;
}

std::vector<std::pair<std::string, std::string>> config_values(const Config& c) {
  auto number = [](double v) { return fmt::format("{}", v); };
  auto flag = [](bool v) { return std::string(v ? "true" : "false"); };
  const ModelConfig& m = c.model;
  const DataConfig& d = c.data;
  const TrainConfig& t = c.train;
  const OptimizerConfig& o = c.optimizer;
  return {{"model.frame_channels", std::to_string(m.frame_channels)},
          {"model.input_height", std::to_string(m.input_height)},
          {"model.input_width", std::to_string(m.input_width)},
          {"model.encoder_width", number(m.encoder.width_multiplier)},
          {"model.encoder_conv6_1", flag(m.encoder.conv6_1)},
          {"model.encoder_final_activation", flag(m.encoder.final_activation)},
          {"model.encoder_batch_norm", flag(m.encoder.batch_norm)},
          {"model.encoder_init", name_of(m.encoder.init)},
          {"model.lstm_hidden", std::to_string(m.lstm_hidden)},
          {"model.lstm_layers", std::to_string(m.lstm_layers)},
          {"model.lstm_bidirectional", flag(m.lstm_bidirectional)},
          {"model.lstm_dropout", number(m.lstm_dropout)},
          {"model.head_dropout", number(m.head_dropout)},
          {"model.head_hidden", std::to_string(m.head_hidden)},
          {"model.standardize_pose", flag(m.standardize_pose)},
          {"model.seed", std::to_string(c.seed)},
          {"data.root", d.root},
          {"data.camera", d.camera},
          {"data.train", d.train},
          {"data.validate", d.validate},
          {"data.test", d.test},
          {"data.steps", std::to_string(d.steps)},
          {"data.stride", std::to_string(d.stride)},
          {"data.batch", std::to_string(d.batch)},
          {"data.shuffle", flag(d.shuffle)},
          {"data.prefetch", std::to_string(d.prefetch)},
          {"data.cache_frames", flag(d.cache_frames)},
          {"data.stats_every", std::to_string(d.stats_every)},
          {"data.mirror", number(d.mirror)},
          {"train.epochs", std::to_string(t.epochs)},
          {"train.max_steps", std::to_string(t.max_steps)},
          {"train.time_budget_minutes", number(t.time_budget_minutes)},
          {"train.checkpoint_every", std::to_string(t.checkpoint_every)},
          {"train.validate", flag(t.validate)},
          {"train.inference_window", std::to_string(t.inference_window)},
          {"train.pretrained", t.pretrained},
          {"train.freeze_encoder", flag(t.freeze_encoder)},
          {"train.precision", name_of(t.precision)},
          {"loss.rotation_weight", number(c.loss.rotation_weight)},
          {"optimizer.type", name_of(o.type)},
          {"optimizer.learning_rate", number(o.learning_rate)},
          {"optimizer.weight_decay", number(o.weight_decay)},
          {"optimizer.lr_decay", number(o.lr_decay)},
          {"optimizer.schedule", name_of(o.schedule)},
          {"optimizer.warmup_steps", std::to_string(o.warmup_steps)},
          {"optimizer.final_fraction", number(o.final_fraction)},
          {"optimizer.initial_accumulator", number(o.initial_accumulator)},
          {"optimizer.adagrad_eps", number(o.adagrad_eps)},
          {"optimizer.beta1", number(o.beta1)},
          {"optimizer.beta2", number(o.beta2)},
          {"optimizer.adam_eps", number(o.adam_eps)},
          {"optimizer.momentum", number(o.momentum)},
          {"clip.max_norm", number(c.clip.max_norm)},
          {"clip.scope", name_of(c.clip.scope)},
          {"gemm.backend", name_of(c.gemm_backend)},
          {"distributed.bucket_mb", number(c.distributed.bucket_mb)},
          {"distributed.overlap", flag(c.distributed.overlap)},
          {"distributed.check_every", std::to_string(c.distributed.check_every)},
          {"distributed.timeout_seconds", number(c.distributed.timeout_seconds)},
          {"distributed.devices", c.distributed.devices}};
}

std::string config_to_yaml(const Config& config) {
  static const std::set<std::string> text_keys = {"model.encoder_init", "data.root",     "data.camera",
                                                  "data.train",         "data.validate", "data.test",
                                                  "train.pretrained",   "train.precision",    "optimizer.type", "optimizer.schedule",
                                                  "clip.scope",         "gemm.backend",   "distributed.devices"};
  YAML::Emitter out;
  out << YAML::BeginMap;
  std::string section;
  for (const auto& [dotted, value] : config_values(config)) {
    const std::string name = dotted.substr(0, dotted.find('.')), key = dotted.substr(dotted.find('.') + 1);
    if (name != section) {
      if (!section.empty()) out << YAML::EndMap;
      out << YAML::Key << name << YAML::Value << YAML::BeginMap;
      section = name;
    }
    out << YAML::Key << key << YAML::Value;
    if (text_keys.count(dotted))
      out << YAML::DoubleQuoted << value;
    else
      out << value;
  }
  out << YAML::EndMap << YAML::EndMap;
  return std::string(out.c_str()) + "\n";
}

std::vector<ConfigChange> config_changes(const Config& before, const Config& after) {
  // Sequence lists compare by the sequences they name ("00 01" is "00,01" is "0-1").
  auto canonical = [](const std::string& key, const std::string& value) {
    if (key != "data.train" && key != "data.validate" && key != "data.test") return value;
    try {
      std::string ids;
      for (const auto& id : parse_sequence_list(value)) ids += (ids.empty() ? "" : " ") + id;
      return ids;
    } catch (const Error&) {
      return value;
    }
  };
  const auto a = config_values(before), b = config_values(after);
  std::vector<ConfigChange> changes;
  for (size_t i = 0; i < a.size(); ++i) {
    const std::string& key = a[i].first;
    if (canonical(key, a[i].second) == canonical(key, b[i].second)) continue;
    const bool allowed = std::find(kResumableKeys.begin(), kResumableKeys.end(), key) != kResumableKeys.end();
    changes.push_back({key, a[i].second, b[i].second, allowed});
  }
  return changes;
}

Config load_config(const std::string& path) {
  // A regular file of at most 1 MiB (the configs here are 2 KB): a FIFO or /dev/zero is refused
  // instead of blocking or reading without end.
  return parse_config(read_text_file(path, "config", size_t(1) << 20), path);
}

}  // namespace magicvo
