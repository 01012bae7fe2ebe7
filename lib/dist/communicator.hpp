#pragma once
// The processes of a data-parallel run. With MPI in the build and the program started by mpirun
// (or a scheduler that sets up an MPI job), every process is a rank of MPI's world; otherwise the
// world is this one process, and every exchange below is a copy or nothing.
//
// Every exchange is point to point and waited for with a deadline, so a rank that died, hangs or
// was stopped is named (rank and what was expected of it) instead of waited for forever; then the
// whole job is aborted. Sums are taken in rank order, so every rank gets the same bits whatever
// the timing.
#include <cstddef>
#include <cstdint>
#include <string>
#include <vector>

namespace magicvo {

class Communicator {
 public:
  // This process's world: initialises MPI once when the process was launched as part of an MPI
  // job (Open MPI's, or PMI's variables are set), and finalises it at exit.
  static Communicator& world();
  // Whether the build has MPI (MAGICVO_WITH_MPI): without it every process is a world of one.
  static bool built_with_mpi();
  // The number of processes the launcher started (mpirun's or PMI's variables; 1 without one),
  // known before MPI is initialised.
  static int launched_size();
  // "rank R of N: " for a process the launcher started as one of several, known before MPI is
  // initialised (mpirun prints every rank's errors into one stream: each must say whose it is);
  // empty for a process alone.
  static std::string rank_prefix();

  int rank() const { return rank_; }
  int size() const { return size_; }
  // Among the ranks on this machine: picks the device.
  int local_rank() const { return local_rank_; }
  int local_size() const { return local_size_; }
  bool distributed() const { return size_ > 1; }
  bool is_root() const { return rank_ == 0; }

  // How long one exchange may wait for a peer before the job is aborted naming it.
  void set_timeout(double seconds) { timeout_seconds_ = seconds; }
  double timeout() const { return timeout_seconds_; }

  // values[i] = sum over ranks r = 0, 1, ... of rank r's values[i], added in that order. Reduce-
  // scatter then all-gather: each rank sends and receives 2 (N-1)/N of the data. `what` names the
  // exchange in a timeout's message.
  template <typename T>
  void sum_in_rank_order(T* values, size_t count, const std::string& what);

  // Every rank's bytes, in rank order (sizes may differ). `timeout_seconds` (0: timeout()) is for
  // exchanges that follow long local work of unequal length, such as a validation pass.
  std::vector<std::vector<uint8_t>> gather_all(const void* data, size_t bytes, const std::string& what,
                                               double timeout_seconds = 0);
  // Waits until every rank has arrived.
  void barrier(const std::string& what, double timeout_seconds = 0);

  // Ends the whole job (every rank) after printing `message` on this rank, after rank_prefix()
  // unless the message names its rank already. In a world of one it
  // returns, and the caller reports the error as usual.
  void abort_job(const std::string& message, int code = 1);
  // For the program's last word on an error: ends the job if this process is a rank of one (the
  // others would wait for it until their timeout), else does nothing.
  static void abort_job_if_distributed(const std::string& message, int code = 1);

  ~Communicator();
  Communicator(const Communicator&) = delete;
  Communicator& operator=(const Communicator&) = delete;

 private:
  Communicator();
  // The blocks of one exchange: `count` elements cut into size() contiguous chunks.
  std::pair<size_t, size_t> chunk(size_t count, int index) const;

  int rank_ = 0, size_ = 1, local_rank_ = 0, local_size_ = 1;
  double timeout_seconds_ = 300;
  bool initialised_mpi_ = false;
  int next_tag_ = 0;  // every exchange gets fresh tags, so two exchanges never mix their messages
  std::vector<uint8_t> scratch_;
};

// The ranks' share of one global batch of `total` windows: rank r takes a contiguous run, the
// first total % N ranks one more, so windows keep their order (rank 0's first) and rank 0 has one
// whenever the batch has any.
struct BatchShare {
  size_t first = 0, count = 0;
};
BatchShare batch_share(size_t total, int rank, int ranks);

}  // namespace magicvo
