#include "dist/communicator.hpp"

#include <algorithm>
#include <chrono>
#include <climits>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <thread>

#include "build_options.hpp"
#include "core/error.hpp"

#ifdef MAGICVO_WITH_MPI
// The C API only: Open MPI's deprecated C++ bindings would need a library of their own.
#define OMPI_SKIP_MPICXX 1
#define MPICH_SKIP_MPICXX 1
#include <mpi.h>
#endif

namespace magicvo {

BatchShare batch_share(size_t total, int rank, int ranks) {
  const size_t n = size_t(ranks), r = size_t(rank), base = total / n, extra = total % n;
  return {r * base + std::min(r, extra), base + (r < extra ? 1 : 0)};
}

bool Communicator::built_with_mpi() {
#ifdef MAGICVO_WITH_MPI
  return true;
#else
  return false;
#endif
}

namespace {
Communicator* constructed_world = nullptr;
}

int Communicator::launched_size() {
  for (const char* variable : {"OMPI_COMM_WORLD_SIZE", "PMI_SIZE"})
    if (const char* value = std::getenv(variable)) return std::max(1, std::atoi(value));
  return 1;
}

std::string Communicator::rank_prefix() {
  const int size = launched_size();
  if (size <= 1) return "";
  for (const char* variable : {"OMPI_COMM_WORLD_RANK", "PMI_RANK"})
    if (const char* value = std::getenv(variable)) return fmt::format("rank {} of {}: ", std::atoi(value), size);
  return fmt::format("one of {} ranks: ", size);
}

Communicator& Communicator::world() {
  static Communicator world;
  constructed_world = &world;
  return world;
}

void Communicator::abort_job_if_distributed(const std::string& message, int code) {
  if (constructed_world && constructed_world->distributed()) constructed_world->abort_job(message, code);
}

std::pair<size_t, size_t> Communicator::chunk(size_t count, int index) const {
  const BatchShare share = batch_share(count, index, size_);
  return {share.first, share.count};
}

#ifndef MAGICVO_WITH_MPI

Communicator::Communicator() {
  // N processes that each trained alone would write the same files: refused.
  if (launched_size() > 1)
    fail("started as one of {} processes, but this build has no MPI: install libopenmpi-dev and openmpi-bin "
         "(scripts/setup.sh does) and build again, or run one process",
         launched_size());
}
Communicator::~Communicator() = default;
template <typename T>
void Communicator::sum_in_rank_order(T*, size_t, const std::string&) {}
std::vector<std::vector<uint8_t>> Communicator::gather_all(const void* data, size_t bytes, const std::string&, double) {
  const auto* begin = static_cast<const uint8_t*>(data);
  return {std::vector<uint8_t>(begin, begin + bytes)};
}
void Communicator::barrier(const std::string&, double) {}
void Communicator::abort_job(const std::string&, int) {}

#else

namespace {

// Whether this process was started as part of an MPI job: then MPI_Init joins it. A plain run
// never initialises MPI (a singleton MPI_Init would start a runtime for nothing).
bool launched_by_mpi() {
  for (const char* variable : {"OMPI_COMM_WORLD_SIZE", "PMIX_RANK", "PMI_SIZE", "PMI_RANK"})
    if (std::getenv(variable)) return true;
  return false;
}

void check(int status, const char* call) {
  if (status != MPI_SUCCESS) {
    char text[MPI_MAX_ERROR_STRING];
    int length = 0;
    MPI_Error_string(status, text, &length);
    fail("MPI: {} failed: {}", call, std::string(text, size_t(length)));
  }
}

constexpr int kTagSpace = 30000;  // MPI guarantees tags up to 32767

}  // namespace

Communicator::Communicator() {
  if (!launched_by_mpi()) return;
  int already = 0;
  MPI_Initialized(&already);
  if (!already) {
    int provided = 0;
    // Serialized: the gradient exchange may run on its own thread, never two threads at once.
    check(MPI_Init_thread(nullptr, nullptr, MPI_THREAD_SERIALIZED, &provided), "MPI_Init_thread");
    if (provided < MPI_THREAD_SERIALIZED)
      fail("MPI: the library offers thread level {} (needed: MPI_THREAD_SERIALIZED)", provided);
    initialised_mpi_ = true;
  }
  MPI_Comm_rank(MPI_COMM_WORLD, &rank_);
  MPI_Comm_size(MPI_COMM_WORLD, &size_);
  MPI_Comm local;
  check(MPI_Comm_split_type(MPI_COMM_WORLD, MPI_COMM_TYPE_SHARED, rank_, MPI_INFO_NULL, &local), "MPI_Comm_split_type");
  MPI_Comm_rank(local, &local_rank_);
  MPI_Comm_size(local, &local_size_);
  MPI_Comm_free(&local);
  // A failed exchange is reported by this class, naming the peer, instead of MPI's default abort.
  MPI_Comm_set_errhandler(MPI_COMM_WORLD, MPI_ERRORS_RETURN);
}

Communicator::~Communicator() {
  int finalized = 0;
  MPI_Finalized(&finalized);
  if (initialised_mpi_ && !finalized) MPI_Finalize();
}

namespace {

// Waits for every request, polling, until the deadline; then names the peers still owed.
void wait_for(std::vector<MPI_Request>& requests, const std::vector<int>& peers, const std::vector<const char*>& roles,
              double timeout_seconds, int rank, const std::string& what, Communicator& world) {
  const auto deadline = std::chrono::steady_clock::now() + std::chrono::duration<double>(timeout_seconds);
  std::vector<int> finished(requests.size());
  size_t open = requests.size();
  for (size_t polls = 0; open > 0; ++polls) {
    int count = 0;
    check(MPI_Testsome(int(requests.size()), requests.data(), &count, finished.data(), MPI_STATUSES_IGNORE),
          "MPI_Testsome");
    if (count != MPI_UNDEFINED) open -= size_t(count);
    if (open == 0) break;
    if (std::chrono::steady_clock::now() > deadline) {
      std::string owed;
      for (size_t i = 0; i < requests.size(); ++i) {
        if (requests[i] == MPI_REQUEST_NULL) continue;
        const bool named = i > 0 && requests[i - 1] != MPI_REQUEST_NULL && peers[i - 1] == peers[i];
        owed += named ? fmt::format(", {}", roles[i]) : fmt::format("{}rank {} ({}", owed.empty() ? "" : "), ", peers[i], roles[i]);
      }
      owed += ")";
      world.abort_job(fmt::format("rank {}: {}: nothing from {} within {} s (a rank died, hangs or was stopped); "
                                  "stopping every rank",
                                  rank, what, owed, timeout_seconds),
                      3);
    }
    // Spin briefly (an exchange on one machine takes microseconds), then yield the core: the
    // ranks may share the machine's cores with each other and with the device's threads.
    if (polls > 200) std::this_thread::sleep_for(std::chrono::microseconds(polls > 2000 ? 500 : 50));
  }
}

template <typename T>
MPI_Datatype mpi_type();
template <>
MPI_Datatype mpi_type<float>() { return MPI_FLOAT; }
template <>
MPI_Datatype mpi_type<double>() { return MPI_DOUBLE; }

}  // namespace

template <typename T>
void Communicator::sum_in_rank_order(T* values, size_t count, const std::string& what) {
  if (size_ == 1 || count == 0) return;
  const int tag = next_tag_;
  next_tag_ = (next_tag_ + 2) % kTagSpace;
  const auto [mine, mine_count] = chunk(count, rank_);
  if (mine_count > size_t(INT_MAX) || count / size_t(size_) > size_t(INT_MAX))
    fail("{}: {} elements are too many for one exchange over {} ranks", what, count, size_);
  scratch_.resize(mine_count * sizeof(T) * size_t(size_));
  T* received = reinterpret_cast<T*>(scratch_.data());  // rank q's copy of my chunk at q * mine_count
  // Reduce-scatter: my chunk from every rank, every other chunk to its owner.
  std::vector<MPI_Request> requests;
  std::vector<int> peers;
  std::vector<const char*> roles;
  for (int q = 0; q < size_; ++q) {
    if (q == rank_) continue;
    const auto [begin, length] = chunk(count, q);
    requests.emplace_back();
    check(MPI_Irecv(received + size_t(q) * mine_count, int(mine_count), mpi_type<T>(), q, tag, MPI_COMM_WORLD,
                    &requests.back()), "MPI_Irecv");
    peers.push_back(q), roles.push_back("its part of the sum");
    requests.emplace_back();
    check(MPI_Isend(values + begin, int(length), mpi_type<T>(), q, tag, MPI_COMM_WORLD, &requests.back()), "MPI_Isend");
    peers.push_back(q), roles.push_back("taking my part");
  }
  wait_for(requests, peers, roles, timeout_seconds_, rank_, what, *this);
  // The sum in rank order, whoever arrived first.
  std::copy(values + mine, values + mine + mine_count, received + size_t(rank_) * mine_count);
  for (size_t i = 0; i < mine_count; ++i) {
    T sum = received[i];
    for (int q = 1; q < size_; ++q) sum += received[size_t(q) * mine_count + i];
    values[mine + i] = sum;
  }
  // All-gather: my summed chunk to every rank, every other summed chunk from its owner.
  requests.clear(), peers.clear(), roles.clear();
  for (int q = 0; q < size_; ++q) {
    if (q == rank_) continue;
    const auto [begin, length] = chunk(count, q);
    requests.emplace_back();
    check(MPI_Irecv(values + begin, int(length), mpi_type<T>(), q, tag + 1, MPI_COMM_WORLD, &requests.back()),
          "MPI_Irecv");
    peers.push_back(q), roles.push_back("its summed part");
    requests.emplace_back();
    check(MPI_Isend(values + mine, int(mine_count), mpi_type<T>(), q, tag + 1, MPI_COMM_WORLD, &requests.back()),
          "MPI_Isend");
    peers.push_back(q), roles.push_back("taking my summed part");
  }
  wait_for(requests, peers, roles, timeout_seconds_, rank_, what, *this);
}

std::vector<std::vector<uint8_t>> Communicator::gather_all(const void* data, size_t bytes, const std::string& what,
                                                           double timeout_seconds) {
  const double timeout = timeout_seconds > 0 ? timeout_seconds : timeout_seconds_;
  const auto* begin = static_cast<const uint8_t*>(data);
  std::vector<std::vector<uint8_t>> all(static_cast<size_t>(size_));
  all[size_t(rank_)].assign(begin, begin + bytes);
  if (size_ == 1) return all;
  if (bytes > size_t(INT_MAX)) fail("{}: {} bytes are too many for one exchange", what, bytes);
  const int tag = next_tag_;
  next_tag_ = (next_tag_ + 2) % kTagSpace;
  // First the sizes, then the bytes.
  std::vector<uint64_t> sizes(size_t(size_), 0);
  const uint64_t own = bytes;
  std::vector<MPI_Request> requests;
  std::vector<int> peers;
  std::vector<const char*> roles;
  for (int q = 0; q < size_; ++q) {
    if (q == rank_) continue;
    requests.emplace_back();
    check(MPI_Irecv(&sizes[size_t(q)], 1, MPI_UINT64_T, q, tag, MPI_COMM_WORLD, &requests.back()), "MPI_Irecv");
    peers.push_back(q), roles.push_back("its size");
    requests.emplace_back();
    check(MPI_Isend(&own, 1, MPI_UINT64_T, q, tag, MPI_COMM_WORLD, &requests.back()), "MPI_Isend");
    peers.push_back(q), roles.push_back("taking my size");
  }
  wait_for(requests, peers, roles, timeout, rank_, what, *this);
  requests.clear(), peers.clear(), roles.clear();
  for (int q = 0; q < size_; ++q) {
    if (q == rank_) continue;
    if (sizes[size_t(q)] > size_t(INT_MAX)) fail("{}: rank {} sends {} bytes, too many", what, q, sizes[size_t(q)]);
    all[size_t(q)].resize(sizes[size_t(q)]);
    requests.emplace_back();
    check(MPI_Irecv(all[size_t(q)].data(), int(sizes[size_t(q)]), MPI_BYTE, q, tag + 1, MPI_COMM_WORLD,
                    &requests.back()), "MPI_Irecv");
    peers.push_back(q), roles.push_back("its data");
    requests.emplace_back();
    check(MPI_Isend(begin, int(bytes), MPI_BYTE, q, tag + 1, MPI_COMM_WORLD, &requests.back()), "MPI_Isend");
    peers.push_back(q), roles.push_back("taking my data");
  }
  wait_for(requests, peers, roles, timeout, rank_, what, *this);
  return all;
}

void Communicator::barrier(const std::string& what, double timeout_seconds) {
  gather_all(nullptr, 0, what, timeout_seconds);
}

void Communicator::abort_job(const std::string& message, int code) {
  if (size_ == 1) return;
  const bool named = message.rfind("rank ", 0) == 0;
  std::fprintf(stderr, "error: %s%s\n", named ? "" : fmt::format("rank {} of {}: ", rank_, size_).c_str(),
               message.c_str());
  std::fflush(stderr);
  MPI_Abort(MPI_COMM_WORLD, code);
  std::_Exit(code);  // MPI_Abort does not return; this is for an implementation that does
}

#endif

template void Communicator::sum_in_rank_order<float>(float*, size_t, const std::string&);
template void Communicator::sum_in_rank_order<double>(double*, size_t, const std::string&);

}  // namespace magicvo
