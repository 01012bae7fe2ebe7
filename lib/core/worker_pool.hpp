#pragma once
// A fixed set of host threads that run the parts of one job, each part on its own thread, and
// sleep (on a condition variable, never spinning) between jobs. Used for the host GEMM backend:
// on a CPU OpenCL device the same cores run the device's kernels in between, and a library pool
// that spins while it waits for its next job takes those cores from them (OpenBLAS's did: a
// quarter of a demo step's CPU time was its threads' sched_yield).
#include <condition_variable>
#include <cstddef>
#include <exception>
#include <functional>
#include <mutex>
#include <thread>
#include <vector>

namespace magicvo {

class WorkerPool {
 public:
  // `threads` in all, the caller's included (threads - 1 are started).
  explicit WorkerPool(size_t threads);
  ~WorkerPool();
  WorkerPool(const WorkerPool&) = delete;
  WorkerPool& operator=(const WorkerPool&) = delete;

  size_t threads() const { return workers_.size() + 1; }
  // Runs part(0) .. part(parts - 1), parts <= threads(): part 0 on the caller, part i on worker
  // i - 1, and returns when all have finished. An exception from a part is rethrown here.
  void run(size_t parts, const std::function<void(size_t)>& part);

 private:
  void work(size_t index);

  std::vector<std::thread> workers_;
  std::mutex mutex_;
  std::condition_variable start_, done_;
  const std::function<void(size_t)>* job_ = nullptr;
  size_t parts_ = 0, pending_ = 0;
  unsigned long generation_ = 0;
  bool stopping_ = false;
  std::exception_ptr error_;
  std::mutex run_mutex_;  // one job at a time
};

}  // namespace magicvo
