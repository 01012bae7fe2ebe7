#include "config/config.hpp"

#include <opencv2/core.hpp>

#include <cctype>
#include <cmath>
#include <fstream>
#include <set>
#include <sstream>

#include "core/error.hpp"

namespace magicvo {

namespace {

// OpenCV's YAML reader mishandles trailing comments (it keeps them in text values, and a ':' in
// one can turn a value into a mapping), so comments are removed before it reads the text: a '#'
// at the start of a line or after a space, outside quotes, to the end of its line. Lines stay
// where they are, so the reader's line numbers still point into the file.
std::string without_comments(const std::string& text) {
  std::string out;
  out.reserve(text.size());
  char quote = 0;
  bool in_comment = false;
  for (size_t i = 0; i < text.size(); ++i) {
    const char c = text[i];
    if (c == '\n') {
      in_comment = false;
      quote = 0;
    } else if (in_comment) {
      continue;
    } else if (quote) {
      if (c == quote) quote = 0;
    } else if (c == '"' || c == '\'') {
      quote = c;
    } else if (c == '#' && (i == 0 || std::isspace(static_cast<unsigned char>(text[i - 1])))) {
      in_comment = true;
      continue;
    }
    out += c;
  }
  return out;
}

std::string trimmed(std::string text) {
  while (!text.empty() && std::isspace(static_cast<unsigned char>(text.back()))) text.pop_back();
  size_t start = 0;
  while (start < text.size() && std::isspace(static_cast<unsigned char>(text[start]))) ++start;
  return text.substr(start);
}

// Reads the keys of one section, remembering which were used; finish() rejects the rest.
class Section {
 public:
  Section(const cv::FileNode& node, const std::string& source, std::string name)
      : node_(node), source_(source), name_(std::move(name)) {
    if (!node_.empty() && !node_.isMap()) fail("config {}: '{}' must be a mapping of keys to values", source_, name_);
  }

  double number(const char* key, double fallback, double low = -INFINITY, double high = INFINITY) {
    const cv::FileNode value = get(key);
    if (value.empty()) return fallback;
    if (!value.isReal() && !value.isInt()) fail("config {}: {}.{} must be a number", source_, name_, key);
    const double number = static_cast<double>(value);
    if (!(number >= low && number <= high))
      fail("config {}: {}.{} = {} is outside [{}, {}]", source_, name_, key, number, low, high);
    return number;
  }

  size_t count(const char* key, size_t fallback, size_t low = 0) {
    const double value = number(key, double(fallback), double(low));
    if (value != std::floor(value)) fail("config {}: {}.{} must be a whole number, got {}", source_, name_, key, value);
    return static_cast<size_t>(value);
  }

  bool flag(const char* key, bool fallback) {
    const cv::FileNode value = get(key);
    if (value.empty()) return fallback;
    if (value.isInt() && (int(value) == 0 || int(value) == 1)) return int(value) == 1;
    if (value.isString()) {
      const std::string text = trimmed(value);
      if (text == "true") return true;
      if (text == "false") return false;
    }
    fail("config {}: {}.{} must be true or false (or 1 or 0)", source_, name_, key);
  }

  std::string text(const char* key, const std::string& fallback, const std::set<std::string>& allowed = {}) {
    const cv::FileNode value = get(key);
    if (value.empty()) return fallback;
    if (!value.isString()) fail("config {}: {}.{} must be text", source_, name_, key);
    const std::string text = trimmed(value);
    if (!allowed.empty() && !allowed.count(text)) {
      std::string options;
      for (const auto& a : allowed) options += (options.empty() ? "" : ", ") + a;
      fail("config {}: {}.{} = '{}' is not one of: {}", source_, name_, key, text, options);
    }
    return text;
  }

  void finish() const {
    if (node_.empty()) return;
    for (auto it = node_.begin(); it != node_.end(); ++it) {
      const std::string key = (*it).name();
      if (!used_.count(key)) {
        std::string known;
        for (const auto& k : used_) known += (known.empty() ? "" : ", ") + k;
        fail("config {}: unknown key '{}.{}' (this section reads: {})", source_, name_, key, known);
      }
    }
  }

 private:
  cv::FileNode get(const char* key) {
    used_.insert(key);
    return node_.empty() ? cv::FileNode() : node_[key];
  }
  cv::FileNode node_;
  const std::string& source_;
  std::string name_;
  std::set<std::string> used_;
};

}  // namespace

Config parse_config(const std::string& text, const std::string& source) {
  if (text.rfind("%YAML", 0) != 0)
    fail("config {}: the first line must be '%YAML:1.0' (OpenCV's YAML reader requires it)", source);
  cv::FileStorage storage;
  try {
    storage.open(without_comments(text), cv::FileStorage::READ | cv::FileStorage::MEMORY | cv::FileStorage::FORMAT_YAML);
  } catch (const cv::Exception& error) {
    fail("config {}: not valid YAML: {}", source, error.err);
  }
  const cv::FileNode root = storage.root();
  const std::set<std::string> sections = {"model", "data", "train", "loss", "optimizer", "clip"};
  for (auto it = root.begin(); it != root.end(); ++it)
    if (!sections.count((*it).name()))
      fail("config {}: unknown section '{}' (known: clip, data, loss, model, optimizer, train)", source, (*it).name());

  Config config;
  config.source = source;
  config.text = text;

  Section model(root["model"], source, "model");
  ModelConfig& m = config.model;
  m.frame_channels = model.count("frame_channels", m.frame_channels, 1);
  m.input_height = model.count("input_height", m.input_height, 1);
  m.input_width = model.count("input_width", m.input_width, 1);
  m.encoder.width_multiplier = model.number("encoder_width", m.encoder.width_multiplier, 1e-6);
  m.encoder.conv6_1 = model.flag("encoder_conv6_1", m.encoder.conv6_1);
  m.encoder.final_activation = model.flag("encoder_final_activation", m.encoder.final_activation);
  m.encoder.init = model.text("encoder_init", m.encoder.init, {"flownet", "pytorch"});
  m.lstm_hidden = model.count("lstm_hidden", m.lstm_hidden, 1);
  m.lstm_layers = model.count("lstm_layers", m.lstm_layers, 1);
  m.lstm_dropout = model.number("lstm_dropout", m.lstm_dropout, 0.0, 0.999);
  m.head_dropout = model.number("head_dropout", m.head_dropout, 0.0, 0.999);
  m.head_hidden = model.count("head_hidden", m.head_hidden, 1);
  m.standardize_pose = model.flag("standardize_pose", m.standardize_pose);
  config.seed = model.count("seed", config.seed);
  model.finish();

  Section data(root["data"], source, "data");
  DataConfig& d = config.data;
  d.root = data.text("root", d.root);
  d.camera = data.text("camera", d.camera, {"image_0", "image_1", "image_2", "image_3"});
  d.train = data.text("train", d.train);
  d.validate = data.text("validate", d.validate);
  d.test = data.text("test", d.test);
  d.steps = data.count("steps", d.steps, 1);
  d.stride = data.count("stride", d.stride, 1);
  d.batch = data.count("batch", d.batch, 1);
  d.shuffle = data.flag("shuffle", d.shuffle);
  d.prefetch = data.count("prefetch", d.prefetch);
  d.cache_frames = data.flag("cache_frames", d.cache_frames);
  d.stats_every = data.count("stats_every", d.stats_every, 1);
  data.finish();

  Section train(root["train"], source, "train");
  TrainConfig& t = config.train;
  t.epochs = train.count("epochs", t.epochs, 1);
  t.max_steps = train.count("max_steps", t.max_steps);
  t.time_budget_minutes = train.number("time_budget_minutes", t.time_budget_minutes, 0.0);
  t.checkpoint_every = train.count("checkpoint_every", t.checkpoint_every, 1);
  t.validate = train.flag("validate", t.validate);
  t.inference_window = train.count("inference_window", t.inference_window);
  t.pretrained = train.text("pretrained", t.pretrained);
  t.freeze_encoder = train.flag("freeze_encoder", t.freeze_encoder);
  train.finish();

  Section loss(root["loss"], source, "loss");
  config.loss.rotation_weight = loss.number("rotation_weight", config.loss.rotation_weight, 0.0);
  loss.finish();

  Section optimizer(root["optimizer"], source, "optimizer");
  OptimizerConfig& o = config.optimizer;
  o.type = optimizer.text("type", o.type, {"adagrad", "adam", "sgd"});
  o.learning_rate = optimizer.number("learning_rate", o.learning_rate, 1e-12);
  o.weight_decay = optimizer.number("weight_decay", o.weight_decay, 0.0);
  o.lr_decay = optimizer.number("lr_decay", o.lr_decay, 0.0);
  o.schedule = optimizer.text("schedule", o.schedule, {"constant", "cosine"});
  o.warmup_steps = optimizer.count("warmup_steps", o.warmup_steps);
  o.final_fraction = optimizer.number("final_fraction", o.final_fraction, 0.0, 1.0);
  o.initial_accumulator = optimizer.number("initial_accumulator", o.initial_accumulator, 0.0);
  o.adagrad_eps = optimizer.number("adagrad_eps", o.adagrad_eps, 0.0);
  o.beta1 = optimizer.number("beta1", o.beta1, 0.0, 0.999999);
  o.beta2 = optimizer.number("beta2", o.beta2, 0.0, 0.999999);
  o.adam_eps = optimizer.number("adam_eps", o.adam_eps, 0.0);
  o.momentum = optimizer.number("momentum", o.momentum, 0.0, 0.999999);
  optimizer.finish();

  Section clip(root["clip"], source, "clip");
  config.clip.max_norm = clip.number("max_norm", config.clip.max_norm, 0.0);
  config.clip.scope = clip.text("scope", config.clip.scope, {"lstm", "all"});
  clip.finish();
  return config;
}

Config load_config(const std::string& path) {
  std::ifstream file(path);
  if (!file) fail("config {}: cannot open the file", path);
  std::ostringstream text;
  text << file.rdbuf();
  return parse_config(text.str(), path);
}

}  // namespace magicvo
