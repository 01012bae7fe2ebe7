#include "trainers/run_logs.hpp"

#include <fmt/format.h>

#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <sstream>

#include "core/error.hpp"
#include "io/output_file.hpp"
#include "trainers/plot.hpp"

namespace magicvo {

namespace fs = std::filesystem;

namespace {

constexpr const char* kTrainHeader = "step,epoch,loss,grad_norm,pairs_per_second,seconds,learning_rate";
constexpr const char* kValidationHeader = "epoch,step,loss,t_rel_percent,r_rel_deg_per_100m,ate_m";

// Field `column` of a CSV row as a number (NaN when missing or not one).
double field(const std::string& line, size_t column) {
  std::istringstream fields(line);
  std::string text;
  for (size_t c = 0; c <= column; ++c)
    if (!std::getline(fields, text, ',')) return NAN;
  char* end = nullptr;
  const double value = std::strtod(text.c_str(), &end);
  return end == text.c_str() ? NAN : value;
}

// The rows of `path` whose `column` is at most `last`, up to the first that is not; the file is
// rewritten with only those (replaced whole, so a kill here loses nothing).
std::vector<std::string> keep_rows_up_to(const std::string& path, size_t column, uint64_t last) {
  std::ifstream in(path);
  std::vector<std::string> kept;
  if (!in) return kept;
  std::string header, line;
  std::getline(in, header);
  while (std::getline(in, line)) {
    const double value = field(line, column);
    if (!(value >= 0) || value > double(last)) break;
    kept.push_back(line);
  }
  in.close();
  std::string text = header + "\n";
  for (const auto& row : kept) text += row + "\n";
  write_file(path, text, "log");
  return kept;
}

}  // namespace

RunLogs::RunLogs(const std::string& folder, bool writes, const Position* resumed_at) : writes_(writes) {
  if (!writes_) return;
  const std::string train_path = (fs::path(folder) / "train_log.csv").string();
  const std::string validation_path = (fs::path(folder) / "validation_log.csv").string();
  const bool continued = resumed_at && fs::exists(train_path);
  if (continued) {
    for (const auto& row : keep_rows_up_to(train_path, 0, resumed_at->step))
      curves_.train_steps.push_back(field(row, 0)), curves_.train_losses.push_back(field(row, 2));
    for (const auto& row : keep_rows_up_to(validation_path, 0, resumed_at->epoch))
      curves_.validation_steps.push_back(field(row, 1)), curves_.validation_losses.push_back(field(row, 2));
  }
  train_ = AppendFile(train_path, !continued, "training log");
  validation_ = AppendFile(validation_path, !continued, "validation log");
  if (!continued) {
    train_.append(std::string(kTrainHeader) + "\n");
    validation_.append(std::string(kValidationHeader) + "\n");
  }
}

void RunLogs::add(const StepRow& r) {
  if (!writes_) return;
  curves_.train_steps.push_back(double(r.step));
  curves_.train_losses.push_back(r.loss);
  train_.append(fmt::format("{},{},{:.6g},{:.6g},{:.3f},{:.3f},{:.6g}\n", r.step, r.epoch, r.loss, r.grad_norm,
                            r.pairs_per_second, r.seconds, r.learning_rate));
}

void RunLogs::add(const ValidationRow& r) {
  if (!writes_) return;
  curves_.validation_steps.push_back(double(r.step));
  curves_.validation_losses.push_back(r.loss);
  validation_.append(fmt::format("{},{},{:.6g},{:.6g},{:.6g},{:.6g}\n", r.epoch, r.step, r.loss, r.t_rel_percent,
                                 r.r_rel_deg_per_100m, r.ate_m));
}

void RunLogs::draw_loss_curve(const std::string& png) const {
  if (!writes_) return;
  const Series train{"training loss (step)", curves_.train_steps, curves_.train_losses, {200, 100, 40}};
  const Series valid{"validation loss (epoch end)", curves_.validation_steps, curves_.validation_losses,
                     {40, 40, 200}, true};
  PlotOptions plot;
  plot.title = "MagicVO training";
  plot.x_label = "step";
  plot.y_label = "loss (eq. 5)";
  plot.log_y = true;
  write_plot(png, {train, valid}, plot);
}

}  // namespace magicvo
