#pragma once
// Per-stage wall time of a context's device work, for `magicvo bench step`. Off by default, and
// then a stage costs nothing. When on, a stage waits for the queue when it opens and when it
// closes, so each stage's time is its own work (at the price of the overlap between host and
// device that an unprofiled run gets; the bench prints both totals).
#include <chrono>
#include <string>
#include <vector>

namespace magicvo {

class Context;

class StageProfile {
 public:
  struct Stage {
    std::string name;
    double seconds = 0;
    size_t calls = 0;
  };

  bool enabled() const { return enabled_; }
  void set_enabled(bool enabled) { enabled_ = enabled; }
  void clear() { stages_.clear(); }
  // Stages in the order they were first seen.
  const std::vector<Stage>& stages() const { return stages_; }
  void add(const std::string& name, double seconds);
  // True while a stage is open: stages do not nest (an inner stage would be counted twice).
  bool open() const { return open_; }
  void set_open(bool open) { open_ = open; }

 private:
  bool enabled_ = false, open_ = false;
  std::vector<Stage> stages_;
};

// Times the enclosing scope as stage `name` of `context`'s profile, when profiling is on and no
// other stage is open.
class ProfiledStage {
 public:
  ProfiledStage(Context& context, const char* name);
  ~ProfiledStage();
  ProfiledStage(const ProfiledStage&) = delete;
  ProfiledStage& operator=(const ProfiledStage&) = delete;

 private:
  Context* context_ = nullptr;  // null when this scope is not timed
  const char* name_;
  std::chrono::steady_clock::time_point start_;
};

}  // namespace magicvo
