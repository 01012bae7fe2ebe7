#include "trainers/run_folder.hpp"

#include <fcntl.h>
#include <sys/file.h>
#include <unistd.h>

#include <cerrno>
#include <cstring>
#include <filesystem>

#include <fmt/format.h>

#include "core/error.hpp"
#include "io/output_file.hpp"
#include "trainers/checkpoint.hpp"

namespace magicvo {

namespace fs = std::filesystem;

namespace {

// What a run writes into its folder, all of which a new run over it replaces.
const char* const kRunFiles[] = {"last.h5",        "last.prev.h5",       "best.h5", "best.prev.h5",
                                 "train_log.csv", "validation_log.csv", "loss.png"};

std::string read_holder(int fd) {
  char text[32] = {};
  const ssize_t n = ::pread(fd, text, sizeof text - 1, 0);
  std::string pid = n > 0 ? std::string(text, size_t(n)) : std::string();
  while (!pid.empty() && (pid.back() == '\n' || pid.back() == ' ')) pid.pop_back();
  return pid.empty() ? "unknown" : pid;
}

}  // namespace

RunFolder::RunFolder(const std::string& folder, std::optional<uint64_t> resumed_step, const std::string& resume_path,
                     bool overwrite) {
  make_folders(folder, "output folder");
  std::error_code error;
  if (::access(folder.c_str(), W_OK) != 0)
    fail("output folder {}: cannot write files there: {}", folder, std::strerror(errno));
  const std::string lock_path = (fs::path(folder) / ".lock").string();
  lock_fd_ = ::open(lock_path.c_str(), O_RDWR | O_CREAT | O_CLOEXEC, 0644);
  if (lock_fd_ < 0) fail("output folder {}: cannot open its lock {}: {}", folder, lock_path, std::strerror(errno));
  if (::flock(lock_fd_, LOCK_EX | LOCK_NB) != 0) {
    const int reason = errno;
    const std::string holder = read_holder(lock_fd_);
    ::close(lock_fd_);
    lock_fd_ = -1;
    if (reason == EWOULDBLOCK)
      fail("output folder {}: another training is writing there (PID {} holds {}); give another --out, or stop "
           "that run first",
           folder, holder, lock_path);
    fail("output folder {}: cannot lock {}: {}", folder, lock_path, std::strerror(reason));
  }
  const std::string pid = std::to_string(::getpid()) + "\n";
  if (::ftruncate(lock_fd_, 0) != 0 || ::pwrite(lock_fd_, pid.data(), pid.size(), 0) != ssize_t(pid.size()))
    fail("output folder {}: cannot write its lock {}: {}", folder, lock_path, std::strerror(errno));

  // Now the folder is ours: what dead writers left, and what a run there already holds.
  for (const auto& removed : remove_stale_temporaries(folder))
    fmt::print("removed {}: a temporary file left by a process that no longer runs\n", removed);
  const fs::path last = fs::path(folder) / "last.h5";
  const bool holds_run = fs::exists(last) || fs::exists(fs::path(folder) / "train_log.csv");
  if (resumed_step && fs::exists(last) && !fs::equivalent(last, resume_path, error)) {
    uint64_t there = 0;
    try {
      there = read_checkpoint_state(last.string()).step;
    } catch (const Error&) {
      there = 0;  // an unreadable last.h5 is no newer run
    }
    if (there > *resumed_step && !overwrite)
      fail("output folder {} holds a run at step {}, newer than --resume {} (step {}): resuming there would replace "
           "its last.h5 and cut its log; resume from {} instead, give another --out, or pass --overwrite",
           folder, there, resume_path, *resumed_step, last.string());
  }
  if (!resumed_step && holds_run) {
    if (!overwrite)
      fail("output folder {} holds a training run ({}): a new run would replace its checkpoints and logs; resume it "
           "with --resume {}, give another --out, or pass --overwrite to start over",
           folder, fs::exists(last) ? last.string() : (fs::path(folder) / "train_log.csv").string(), last.string());
    for (const char* name : kRunFiles) {
      const fs::path path = fs::path(folder) / name;
      if (fs::remove(path, error)) fmt::print("--overwrite: removed {}\n", path.string());
    }
  }
}

RunFolder::~RunFolder() {
  if (lock_fd_ >= 0) ::close(lock_fd_);
}

}  // namespace magicvo
