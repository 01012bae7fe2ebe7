#pragma once
// A training run's output folder has one owner. The root rank holds an exclusive lock on
// <out>/.lock (flock) for the whole training, so a second training into the same folder is refused
// naming the PID that holds it. A folder that holds a run is not started over without
// --overwrite, and a resume from an older step over a newer run is refused: either would replace
// its checkpoints and cut its log. Temporaries that killed writers left behind are removed.
#include <cstdint>
#include <optional>
#include <string>

namespace magicvo {

class RunFolder {
 public:
  // Takes the folder (creating it) for a new run, or for a resume whose checkpoint is at
  // `resumed_step`; `overwrite` lets a new run replace the run there (its files are removed).
  RunFolder(const std::string& folder, std::optional<uint64_t> resumed_step, const std::string& resume_path,
            bool overwrite);
  ~RunFolder();  // the lock is released (and at any exit of the process)
  RunFolder(const RunFolder&) = delete;
  RunFolder& operator=(const RunFolder&) = delete;

 private:
  int lock_fd_ = -1;
};

}  // namespace magicvo
