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

// Raises ConfigError about `key` ("section.key", a section's name, or "" for the file), read at
// `node` of `source`; the message names the file and line itself.
template <typename... Args>
[[noreturn]] void config_fail(const std::string& source, const YAML::Node& node, std::string key,
                              fmt::format_string<Args...> format, Args&&... args) {
  const YAML::Mark mark = node.Mark();
  throw ConfigError(fmt::format(format, std::forward<Args>(args)...), source, mark.is_null() ? 0 : size_t(mark.line) + 1,
                    std::move(key));
}

// A mapping's keys, each once: a key written twice is an error naming both lines (a YAML reader
// would silently keep one of the two values).
std::map<std::string, YAML::Node> keys_of(const YAML::Node& map, const std::string& source, const std::string& name) {
  std::map<std::string, YAML::Node> keys;
  for (auto it = map.begin(); it != map.end(); ++it) {
    if (!it->first.IsScalar()) config_fail(source, it->first, name, "config {}: a key of '{}' is not a name", where(source, it->first), name);
    const std::string key = it->first.Scalar();
    const auto [previous, fresh] = keys.emplace(key, it->second);
    if (!fresh)
      config_fail(source, it->first, name.empty() ? key : name + "." + key, "config {}: '{}{}' is given twice (first at line {})", where(source, it->first),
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
      config_fail(source_, node_, name_, "config {}: section '{}' is empty: give its keys, or remove the line", where(source_, node_), name_);
    if (!node_.IsMap()) config_fail(source_, node_, name_, "config {}: '{}' must be a mapping of keys to values", where(source_, node_), name_);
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
      config_fail(source_, value, name_ + "." + key, "config {}: {}.{} must be a number, got '{}'", where(source_, value), name_, key, text);
    if (!(number >= low && number <= high))
      config_fail(source_, value, name_ + "." + key, "config {}: {}.{} = {} is outside [{}, {}]", where(source_, value), name_, key, text, low, high);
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
      config_fail(source_, value, name_ + "." + key, "config {}: {}.{} must be a whole number written in digits, got '{}'{}", where(source_, value), name_, key,
           text, numeric && as_real != std::floor(as_real) ? "" : numeric ? " (no exponent or decimal point)" : "");
    }
    if (error == std::errc::result_out_of_range || number < low || number > high)
      config_fail(source_, value, name_ + "." + key, "config {}: {}.{} = {} is outside [{}, {}]", where(source_, value), name_, key, text, low, high);
    return number;
  }

  bool flag(const char* key, bool fallback) {
    const YAML::Node value = get(key);
    if (!value) return fallback;
    const std::string text = scalar(value, key, "true or false");
    if (text == "true" || text == "True" || text == "1") return true;
    if (text == "false" || text == "False" || text == "0") return false;
    config_fail(source_, value, name_ + "." + key, "config {}: {}.{} must be true or false (or 1 or 0), got '{}'", where(source_, value), name_, key, text);
  }

  std::string text(const char* key, const std::string& fallback, const std::set<std::string>& allowed = {}) {
    const YAML::Node value = get(key);
    if (!value) return fallback;
    const std::string text = scalar(value, key, "text");
    if (!allowed.empty() && !allowed.count(text)) {
      std::string options;
      for (const auto& a : allowed) options += (options.empty() ? "" : ", ") + a;
      config_fail(source_, value, name_ + "." + key, "config {}: {}.{} = '{}' is not one of: {}", where(source_, value), name_, key, text, options);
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
    config_fail(source_, value, name_ + "." + key, "config {}: {}.{} = '{}' is not one of: {}", where(source_, value), name_, key, text, enum_choices<E>());
  }

  // A list of names: a YAML sequence ([00, 02, 04]) or one text ("00 02 04", "00-10"); returned
  // as the text form that parse_sequence_list reads.
  std::string names(const char* key, const std::string& fallback) {
    const YAML::Node value = get(key);
    if (!value) return fallback;
    std::string joined;
    if (!value.IsSequence()) {
      joined = scalar(value, key, "a list of sequences");
    } else {
      for (const auto& item : value) {
        if (!item.IsScalar()) config_fail(source_, item, name_ + "." + key, "config {}: {}.{} must list sequence names", where(source_, item), name_, key);
        joined += (joined.empty() ? "" : " ") + item.Scalar();
      }
    }
    if (joined.find_first_not_of(" ,\t") == std::string::npos)
      config_fail(source_, value, name_ + "." + key, "config {}: {}.{} names no sequence; give at least one (as [00, 02] or \"00-10\"), or remove the key",
           where(source_, value), name_, key);
    return joined;
  }

  void finish() const {
    for (const auto& [key, value] : keys_)
      if (!used_.count(key)) {
        std::string known;
        for (const auto& k : used_) known += (known.empty() ? "" : ", ") + k;
        config_fail(source_, value, name_ + "." + key, "config {}: unknown key '{}.{}' (this section reads: {})", where(source_, value), name_, key, known);
      }
  }

 private:
  YAML::Node get(const char* key) {
    used_.insert(key);
    const auto found = keys_.find(key);
    if (found == keys_.end()) return YAML::Node(YAML::NodeType::Undefined);
    // `batch:` or `batch: ~` would take the default: say so instead.
    if (found->second.IsNull())
      config_fail(source_, found->second, name_ + "." + key,
                  "config {}: {}.{} has no value (give one, or remove the key to take the default)",
                  where(source_, found->second), name_, key);
    return found->second;
  }
  std::string scalar(const YAML::Node& value, const char* key, const char* kind) const {
    if (!value.IsScalar()) config_fail(source_, value, name_ + "." + key, "config {}: {}.{} must be {}", where(source_, value), name_, key, kind);
    return value.Scalar();
  }
  YAML::Node node_;
  const std::string& source_;
  std::string name_;
  std::map<std::string, YAML::Node> keys_;
  std::set<std::string> used_;
};

// Whether a resumed run may change a key without becoming a different run (config_changes): its
// length and budget, how often it saves and validates, the learning rate, where the data is and
// how it is loaded, how ranks exchange. The model, the data's shape and split, the seed and the
// rest of the optimizer make another run.
enum class Resume { kFixed, kMayChange };
constexpr Resume kFixed = Resume::kFixed, kMayChange = Resume::kMayChange;

constexpr uint64_t kWholeNumberLimit = uint64_t(1) << 53;  // the largest count a double holds exactly

// Every key of a configuration, once: its dotted name, the field it sets, its kind and range, and
// whether a resume may change it. Reading (parse_config), printing (config_values), writing YAML
// (config_to_yaml) and the resume comparison (config_changes) all walk this table; a new key is
// one line here and its field in config.hpp. `Keys` is a visitor with count, number, flag, text,
// names and choice; C is Config or const Config. The order is the order written and printed.
template <typename C, typename Keys>
void for_each_key(C& c, Keys&& keys) {
  // model: the network's sizes and initialisation, and the seed.
  keys.count("model.frame_channels", c.model.frame_channels, kFixed, kFrameChannels, kFrameChannels);  // RGB frames
  keys.count("model.input_height", c.model.input_height, kFixed, 1, 16384);
  keys.count("model.input_width", c.model.input_width, kFixed, 1, 16384);
  keys.number("model.encoder_width", c.model.encoder.width_multiplier, kFixed, 1e-6, 64);  // the encoder's limit
  keys.flag("model.encoder_conv6_1", c.model.encoder.conv6_1, kFixed);
  keys.flag("model.encoder_final_activation", c.model.encoder.final_activation, kFixed);
  keys.flag("model.encoder_batch_norm", c.model.encoder.batch_norm, kFixed);
  keys.choice("model.encoder_init", c.model.encoder.init, kFixed);
  keys.count("model.lstm_hidden", c.model.lstm_hidden, kFixed, 1, 1 << 20);
  keys.count("model.lstm_layers", c.model.lstm_layers, kFixed, 1, 1024);
  keys.flag("model.lstm_bidirectional", c.model.lstm_bidirectional, kFixed);
  keys.number("model.lstm_dropout", c.model.lstm_dropout, kFixed, 0.0, 0.999);
  keys.number("model.head_dropout", c.model.head_dropout, kFixed, 0.0, 0.999);
  keys.count("model.head_hidden", c.model.head_hidden, kFixed, 0, 1 << 20);
  keys.flag("model.standardize_pose", c.model.standardize_pose, kFixed);
  keys.count("model.seed", c.seed, kFixed, 0, UINT64_MAX);
  // data: where the sequences are and how they are cut into windows.
  keys.text("data.root", c.data.root, kMayChange);
  keys.text("data.camera", c.data.camera, kFixed, {"image_0", "image_1", "image_2", "image_3"});
  keys.names("data.train", c.data.train, kFixed);
  keys.names("data.validate", c.data.validate, kFixed);
  keys.names("data.test", c.data.test, kFixed);
  keys.count("data.steps", c.data.steps, kFixed, 1, 1 << 20);
  keys.count("data.stride", c.data.stride, kFixed, 1, 1 << 20);
  keys.count("data.batch", c.data.batch, kFixed, 1, 1 << 20);
  keys.flag("data.shuffle", c.data.shuffle, kFixed);
  keys.count("data.prefetch", c.data.prefetch, kMayChange, 0, 1024);
  keys.flag("data.cache_frames", c.data.cache_frames, kMayChange);
  keys.count("data.stats_every", c.data.stats_every, kFixed, 1, 1 << 30);
  keys.number("data.mirror", c.data.mirror, kFixed, 0, 1);
  keys.choice("data.resize", c.data.resize, kFixed);
  keys.choice("data.layout", c.data.layout, kMayChange);  // where the frames sit, not which windows they make
  keys.number("data.max_time_difference", c.data.max_time_difference, kFixed, 1e-6, 10);
  // train: the run's length, checkpoints, validation and pretrained weights.
  keys.count("train.epochs", c.train.epochs, kMayChange, 1, 1 << 30);
  keys.count("train.max_steps", c.train.max_steps, kMayChange);
  keys.number("train.time_budget_minutes", c.train.time_budget_minutes, kMayChange, 0.0);
  keys.count("train.checkpoint_every", c.train.checkpoint_every, kMayChange, 1);
  keys.flag("train.validate", c.train.validate, kMayChange);
  keys.count("train.inference_window", c.train.inference_window, kMayChange, 0, 1 << 20);
  keys.count("train.inference_batch", c.train.inference_batch, kMayChange, 0, 1 << 20);
  keys.text("train.pretrained", c.train.pretrained, kMayChange);
  keys.flag("train.freeze_encoder", c.train.freeze_encoder, kFixed);
  keys.choice("train.precision", c.train.precision, kFixed);
  // loss: the rotation's weight (eq. 5).
  keys.number("loss.rotation_weight", c.loss.rotation_weight, kFixed, 0.0);
  // optimizer: the update rule and its schedule.
  keys.choice("optimizer.type", c.optimizer.type, kFixed);
  keys.number("optimizer.learning_rate", c.optimizer.learning_rate, kMayChange, 1e-12);
  keys.number("optimizer.weight_decay", c.optimizer.weight_decay, kFixed, 0.0);
  keys.number("optimizer.lr_decay", c.optimizer.lr_decay, kFixed, 0.0);
  keys.choice("optimizer.schedule", c.optimizer.schedule, kFixed);
  keys.count("optimizer.warmup_steps", c.optimizer.warmup_steps, kFixed, 0, uint64_t(1) << 40);
  keys.number("optimizer.final_fraction", c.optimizer.final_fraction, kFixed, 0.0, 1.0);
  keys.number("optimizer.initial_accumulator", c.optimizer.initial_accumulator, kFixed, 0.0);
  keys.number("optimizer.adagrad_eps", c.optimizer.adagrad_eps, kFixed, 0.0);
  keys.number("optimizer.beta1", c.optimizer.beta1, kFixed, 0.0, 0.999999);
  keys.number("optimizer.beta2", c.optimizer.beta2, kFixed, 0.0, 0.999999);
  keys.number("optimizer.adam_eps", c.optimizer.adam_eps, kFixed, 0.0);
  keys.number("optimizer.momentum", c.optimizer.momentum, kFixed, 0.0, 0.999999);
  // clip: the gradient's norm; gemm: the GEMM backend.
  keys.number("clip.max_norm", c.clip.max_norm, kFixed, 0.0);
  keys.choice("clip.scope", c.clip.scope, kFixed);
  keys.choice("gemm.backend", c.gemm_backend, kMayChange);
  // distributed: how ranks exchange gradients and watch each other.
  keys.number("distributed.bucket_mb", c.distributed.bucket_mb, kMayChange, 0.001, 1 << 20);
  keys.flag("distributed.overlap", c.distributed.overlap, kMayChange);
  keys.count("distributed.check_every", c.distributed.check_every, kMayChange);
  keys.number("distributed.timeout_seconds", c.distributed.timeout_seconds, kMayChange, 1.0);
  keys.text("distributed.devices", c.distributed.devices, kMayChange);
}

std::pair<std::string, std::string> split_key(const std::string& dotted) {
  const size_t dot = dotted.find('.');
  return {dotted.substr(0, dot), dotted.substr(dot + 1)};
}

// Collects the sections, in the table's order.
struct SectionNames {
  std::vector<std::string> sections;
  void add(const char* dotted) {
    const std::string section = split_key(dotted).first;
    if (std::find(sections.begin(), sections.end(), section) == sections.end()) sections.push_back(section);
  }
  template <typename T, typename... Range>
  void count(const char* k, T&, Resume, Range...) { add(k); }
  template <typename... Range>
  void number(const char* k, double&, Resume, Range...) { add(k); }
  void flag(const char* k, bool&, Resume) { add(k); }
  void text(const char* k, std::string&, Resume, const std::set<std::string>& = {}) { add(k); }
  void names(const char* k, std::string&, Resume) { add(k); }
  template <typename E>
  void choice(const char* k, E&, Resume) { add(k); }
};

std::vector<std::string> section_names() {
  SectionNames collect;
  Config scratch;
  for_each_key(scratch, collect);
  return collect.sections;
}

// Reads each key of the table from its section (a key that is absent keeps its default).
struct Reader {
  const YAML::Node& root;
  const std::string& source;
  std::map<std::string, Section> sections;

  Section& section_of(const std::string& name) {
    auto found = sections.find(name);
    if (found == sections.end()) found = sections.emplace(name, Section(root, source, name)).first;
    return found->second;
  }
  template <typename T>
  void count(const char* dotted, T& field, Resume, uint64_t low = 0, uint64_t high = kWholeNumberLimit) {
    const auto [section, key] = split_key(dotted);
    field = T(section_of(section).count(key.c_str(), field, low, high));
  }
  void number(const char* dotted, double& field, Resume, double low = -INFINITY, double high = INFINITY) {
    const auto [section, key] = split_key(dotted);
    field = section_of(section).number(key.c_str(), field, low, high);
  }
  void flag(const char* dotted, bool& field, Resume) {
    const auto [section, key] = split_key(dotted);
    field = section_of(section).flag(key.c_str(), field);
  }
  void text(const char* dotted, std::string& field, Resume, const std::set<std::string>& allowed = {}) {
    const auto [section, key] = split_key(dotted);
    field = section_of(section).text(key.c_str(), field, allowed);
  }
  void names(const char* dotted, std::string& field, Resume) {
    const auto [section, key] = split_key(dotted);
    field = section_of(section).names(key.c_str(), field);
  }
  template <typename E>
  void choice(const char* dotted, E& field, Resume) {
    const auto [section, key] = split_key(dotted);
    field = section_of(section).choice(key.c_str(), field);
  }
};

// How a key's value is written: numbers and flags bare, everything else quoted text.
enum class Written { kBare, kText };
// One key's value as text, with how it is written and whether a resume may change it.
struct KeyValue {
  std::string dotted, value;
  Written written;
  Resume resume;
  bool sequence_list;
};

// Collects the table's values as text, in its order.
struct KeyPrinter {
  std::vector<KeyValue> values;
  template <typename T, typename... Range>
  void count(const char* k, const T& v, Resume r, Range...) { values.push_back({k, std::to_string(v), Written::kBare, r, false}); }
  template <typename... Range>
  void number(const char* k, const double& v, Resume r, Range...) {
    values.push_back({k, fmt::format("{}", v), Written::kBare, r, false});
  }
  void flag(const char* k, const bool& v, Resume r) { values.push_back({k, v ? "true" : "false", Written::kBare, r, false}); }
  void text(const char* k, const std::string& v, Resume r, const std::set<std::string>& = {}) {
    values.push_back({k, v, Written::kText, r, false});
  }
  void names(const char* k, const std::string& v, Resume r) { values.push_back({k, v, Written::kText, r, true}); }
  template <typename E>
  void choice(const char* k, const E& v, Resume r) { values.push_back({k, std::string(name_of(v)), Written::kText, r, false}); }
};

std::vector<KeyValue> key_values(const Config& config) {
  KeyPrinter print;
  for_each_key(config, print);
  return std::move(print.values);
}

}  // namespace

Config parse_config(const std::string& text, const std::string& source) {
  std::vector<YAML::Node> documents;
  try {
    documents = YAML::LoadAll(text);
  } catch (const YAML::Exception& error) {
    throw ConfigError(fmt::format("config {}:{}:{}: not valid YAML: {}", source, error.mark.line + 1, error.mark.column + 1, error.msg),
                      source, size_t(error.mark.line) + 1, "");
  }
  // A reader of the first document alone would drop the rest without a word.
  if (documents.size() > 1)
    config_fail(source, documents[1], "", "config {}: {} YAML documents (a second begins at line {}); a config is one document", source,
         documents.size(), documents[1].Mark().line + 1);
  const YAML::Node root = documents.empty() ? YAML::Node() : documents.front();
  // An empty file, comments only or a bare `---` would otherwise train the paper-size model.
  if (root.IsNull() || (root.IsMap() && root.size() == 0))
    config_fail(source, root, "", "config {}: no settings in it (empty, or comments only); start from one of configs/*.yaml", source);
  if (!root.IsMap()) config_fail(source, root, "", "config {}: the file must be a mapping of sections (model:, data:, ...)", source);
  const std::vector<std::string> sections = section_names();
  for (const auto& [name, node] : keys_of(root, source, ""))
    if (std::find(sections.begin(), sections.end(), name) == sections.end()) {
      std::vector<std::string> known = sections;
      std::sort(known.begin(), known.end());
      std::string list;
      for (const auto& k : known) list += (list.empty() ? "" : ", ") + k;
      config_fail(source, node, name, "config {}: unknown section '{}' (known: {})", where(source, node), name, list);
    }

  Config config;
  config.source = source;
  config.text = text;
  Reader reader{root, source, {}};
  for_each_key(config, reader);
  for (const auto& name : sections) reader.section_of(name).finish();
  return config;
}

std::vector<ConfigItem> config_items(const Config& config) {
  std::vector<ConfigItem> items;
  for (auto& key : key_values(config))
    items.push_back({std::move(key.dotted), std::move(key.value), key.written == Written::kText});
  return items;
}

std::vector<std::pair<std::string, std::string>> config_values(const Config& config) {
  std::vector<std::pair<std::string, std::string>> values;
  for (auto& item : config_items(config)) values.emplace_back(std::move(item.key), std::move(item.value));
  return values;
}

std::string config_to_yaml(const Config& config) {
  YAML::Emitter out;
  out << YAML::BeginMap;
  std::string section;
  for (const auto& key : key_values(config)) {
    const auto [name, leaf] = split_key(key.dotted);
    if (name != section) {
      if (!section.empty()) out << YAML::EndMap;
      out << YAML::Key << name << YAML::Value << YAML::BeginMap;
      section = name;
    }
    out << YAML::Key << leaf << YAML::Value;
    if (key.written == Written::kText)
      out << YAML::DoubleQuoted << key.value;
    else
      out << key.value;
  }
  out << YAML::EndMap << YAML::EndMap;
  return std::string(out.c_str()) + "\n";
}

std::vector<ConfigChange> config_changes(const Config& before, const Config& after) {
  // Sequence lists compare by the sequences they name ("00 01" is "00,01" is "0-1").
  auto canonical = [](const KeyValue& key) {
    if (!key.sequence_list) return key.value;
    try {
      std::string ids;
      for (const auto& id : parse_sequence_list(key.value)) ids += (ids.empty() ? "" : " ") + id;
      return ids;
    } catch (const Error&) {
      return key.value;
    }
  };
  const auto a = key_values(before), b = key_values(after);
  std::vector<ConfigChange> changes;
  for (size_t i = 0; i < a.size(); ++i) {
    if (canonical(a[i]) == canonical(b[i])) continue;
    changes.push_back({a[i].dotted, a[i].value, b[i].value, a[i].resume == Resume::kMayChange});
  }
  return changes;
}

std::vector<std::string> resumable_keys() {
  std::vector<std::string> keys;
  for (const auto& key : key_values(Config{}))
    if (key.resume == Resume::kMayChange) keys.push_back(key.dotted);
  return keys;
}

Config load_config(const std::string& path) {
  // A regular file of at most 1 MiB (the configs here are 2 KB): a FIFO or /dev/zero is refused
  // instead of blocking or reading without end.
  return parse_config(read_text_file(path, "config", size_t(1) << 20), path);
}

}  // namespace magicvo
