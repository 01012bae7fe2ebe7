#pragma once
// A training run's two CSV logs in its output folder, train_log.csv (a row per step) and
// validation_log.csv (a row per validation), with their loss columns kept in memory for the loss
// curve. Only the rank that writes (the root) opens files; the others' rows go nowhere. A resumed
// run's logs keep their rows up to the checkpoint's step (or epoch), read once here, so that the
// curve shows the whole run and no row written after the checkpoint by a killed run repeats.
#include <cstdint>
#include <fstream>

#include "io/output_file.hpp"
#include <string>
#include <vector>

namespace magicvo {

struct StepRow {
  uint64_t step = 0;
  size_t epoch = 0;  // 1 for the first
  double loss = 0, grad_norm = 0, pairs_per_second = 0, seconds = 0, learning_rate = 0;
};

struct ValidationRow {
  uint64_t epoch = 0, step = 0;
  double loss = 0, t_rel_percent = 0, r_rel_deg_per_100m = 0, ate_m = 0;
};

// The loss columns of both logs: what the loss curve draws.
struct LossCurves {
  std::vector<double> train_steps, train_losses, validation_steps, validation_losses;
};

class RunLogs {
 public:
  // resumed_at: the checkpoint's step and epoch when resuming (the rows after them are dropped).
  struct Position {
    uint64_t step = 0, epoch = 0;
  };
  RunLogs(const std::string& folder, bool writes, const Position* resumed_at);

  void add(const StepRow& row);  // flushed at once: a killed run's log shows every step it finished
  void add(const ValidationRow& row);
  void draw_loss_curve(const std::string& png) const;
  const LossCurves& curves() const { return curves_; }

 private:
  bool writes_;
  AppendFile train_, validation_;
  LossCurves curves_;
};

}  // namespace magicvo
