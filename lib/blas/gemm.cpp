#include "blas/gemm.hpp"

#include <cblas.h>
#include <clblast.h>

#include <cstdlib>
#include <memory>
#include <mutex>
#include <map>
#include <vector>
#include <unordered_map>

#include "core/error.hpp"
#include "core/worker_pool.hpp"
#include "runtime/launch.hpp"

namespace magicvo {

std::string clblast_status_name(int status) {
  using clblast::StatusCode;
  switch (static_cast<StatusCode>(status)) {
#define MAGICVO_CLBLAST_STATUS(name) \
  case StatusCode::name:             \
    return #name;
    MAGICVO_CLBLAST_STATUS(kSuccess)
    MAGICVO_CLBLAST_STATUS(kOpenCLCompilerNotAvailable)
    MAGICVO_CLBLAST_STATUS(kTempBufferAllocFailure)
    MAGICVO_CLBLAST_STATUS(kOpenCLOutOfResources)
    MAGICVO_CLBLAST_STATUS(kOpenCLOutOfHostMemory)
    MAGICVO_CLBLAST_STATUS(kOpenCLBuildProgramFailure)
    MAGICVO_CLBLAST_STATUS(kInvalidValue)
    MAGICVO_CLBLAST_STATUS(kInvalidCommandQueue)
    MAGICVO_CLBLAST_STATUS(kInvalidMemObject)
    MAGICVO_CLBLAST_STATUS(kInvalidBinary)
    MAGICVO_CLBLAST_STATUS(kInvalidBuildOptions)
    MAGICVO_CLBLAST_STATUS(kInvalidProgram)
    MAGICVO_CLBLAST_STATUS(kInvalidProgramExecutable)
    MAGICVO_CLBLAST_STATUS(kInvalidKernelName)
    MAGICVO_CLBLAST_STATUS(kInvalidKernelDefinition)
    MAGICVO_CLBLAST_STATUS(kInvalidKernel)
    MAGICVO_CLBLAST_STATUS(kInvalidArgIndex)
    MAGICVO_CLBLAST_STATUS(kInvalidArgValue)
    MAGICVO_CLBLAST_STATUS(kInvalidArgSize)
    MAGICVO_CLBLAST_STATUS(kInvalidKernelArgs)
    MAGICVO_CLBLAST_STATUS(kInvalidLocalNumDimensions)
    MAGICVO_CLBLAST_STATUS(kInvalidLocalThreadsTotal)
    MAGICVO_CLBLAST_STATUS(kInvalidLocalThreadsDim)
    MAGICVO_CLBLAST_STATUS(kInvalidGlobalOffset)
    MAGICVO_CLBLAST_STATUS(kInvalidEventWaitList)
    MAGICVO_CLBLAST_STATUS(kInvalidEvent)
    MAGICVO_CLBLAST_STATUS(kInvalidOperation)
    MAGICVO_CLBLAST_STATUS(kInvalidBufferSize)
    MAGICVO_CLBLAST_STATUS(kInvalidGlobalWorkSize)
    MAGICVO_CLBLAST_STATUS(kNotImplemented)
    MAGICVO_CLBLAST_STATUS(kInvalidMatrixA)
    MAGICVO_CLBLAST_STATUS(kInvalidMatrixB)
    MAGICVO_CLBLAST_STATUS(kInvalidMatrixC)
    MAGICVO_CLBLAST_STATUS(kInvalidVectorX)
    MAGICVO_CLBLAST_STATUS(kInvalidVectorY)
    MAGICVO_CLBLAST_STATUS(kInvalidDimension)
    MAGICVO_CLBLAST_STATUS(kInvalidLeadDimA)
    MAGICVO_CLBLAST_STATUS(kInvalidLeadDimB)
    MAGICVO_CLBLAST_STATUS(kInvalidLeadDimC)
    MAGICVO_CLBLAST_STATUS(kInvalidIncrementX)
    MAGICVO_CLBLAST_STATUS(kInvalidIncrementY)
    MAGICVO_CLBLAST_STATUS(kInsufficientMemoryA)
    MAGICVO_CLBLAST_STATUS(kInsufficientMemoryB)
    MAGICVO_CLBLAST_STATUS(kInsufficientMemoryC)
    MAGICVO_CLBLAST_STATUS(kInsufficientMemoryX)
    MAGICVO_CLBLAST_STATUS(kInsufficientMemoryY)
    MAGICVO_CLBLAST_STATUS(kInsufficientMemoryTemp)
    MAGICVO_CLBLAST_STATUS(kInvalidBatchCount)
    MAGICVO_CLBLAST_STATUS(kInvalidOverrideKernel)
    MAGICVO_CLBLAST_STATUS(kMissingOverrideParameter)
    MAGICVO_CLBLAST_STATUS(kInvalidLocalMemUsage)
    MAGICVO_CLBLAST_STATUS(kNoHalfPrecision)
    MAGICVO_CLBLAST_STATUS(kNoDoublePrecision)
    MAGICVO_CLBLAST_STATUS(kInvalidVectorScalar)
    MAGICVO_CLBLAST_STATUS(kInsufficientMemoryScalar)
    MAGICVO_CLBLAST_STATUS(kDatabaseError)
    MAGICVO_CLBLAST_STATUS(kUnknownError)
    MAGICVO_CLBLAST_STATUS(kUnexpectedError)
#undef MAGICVO_CLBLAST_STATUS
  }
  return "status " + std::to_string(status);
}

namespace {

bool is_pocl_cpu(const DeviceEntry& device) {
  return device.is_cpu && device.platform_name.find("Portable Computing Language") != std::string::npos;
}

bool defaults_requested() {
  const char* env = std::getenv("MAGICVO_GEMM_DEFAULTS");
  return env && std::string(env) == "1";
}

// Hand-picked Xgemm parameters for PoCL on x86 CPUs (`magicvo bench gemm` prints them against the
// database's fallback, side by side; about 4-5x on the encoder's shapes on two cores).
const std::unordered_map<std::string, size_t> kPoclXgemm = {
    {"GEMMK", 0}, {"KREG", 1}, {"KWG", 32}, {"KWI", 2},  {"MDIMA", 8}, {"MDIMC", 8}, {"MWG", 64}, {"NDIMB", 8},
    {"NDIMC", 8}, {"NWG", 64}, {"SA", 1},   {"SB", 1},   {"STRM", 0},  {"STRN", 0},  {"VWM", 8},  {"VWN", 8}};

struct DeviceTuning {
  GemmTuning tuning;
  // The database's parameters per precision, read before the first override so they can be restored.
  std::unordered_map<int, std::unordered_map<std::string, size_t>> database;
};

std::mutex tuning_mutex;
std::map<cl_device_id, DeviceTuning> tunings;

std::vector<clblast::Precision> precisions_of(Context& context) {
  if (context.has_fp64()) return {clblast::Precision::kSingle, clblast::Precision::kDouble};
  return {clblast::Precision::kSingle};
}

void check_status(clblast::StatusCode status, const char* call, Context& context) {
  if (status != clblast::StatusCode::kSuccess)
    fail("CLBlast {}(Xgemm) on '{}' failed: {}", call, context.info().name,
         clblast_status_name(static_cast<int>(status)));
}

void apply(Context& context, DeviceTuning& state, GemmTuning tuning) {
  const cl_device_id id = context.device()();
  for (auto precision : precisions_of(context)) {
    const auto& parameters = tuning == GemmTuning::kPinned ? kPoclXgemm : state.database.at(static_cast<int>(precision));
    check_status(clblast::OverrideParameters(id, "Xgemm", precision, parameters), "OverrideParameters", context);
  }
  state.tuning = tuning;
}

// The device's tuning state, set up on first use with the rule in gemm.hpp.
DeviceTuning& tuning_state(Context& context) {
  const cl_device_id id = context.device()();
  auto found = tunings.find(id);
  if (found != tunings.end()) return found->second;
  DeviceTuning state{GemmTuning::kDatabase, {}};
  for (auto precision : precisions_of(context)) {
    auto& parameters = state.database[static_cast<int>(precision)];
    check_status(clblast::RetrieveParameters(id, "Xgemm", precision, parameters), "RetrieveParameters", context);
  }
  DeviceTuning& stored = tunings.emplace(id, std::move(state)).first->second;
  if (!defaults_requested() && is_pocl_cpu(context.info())) apply(context, stored, GemmTuning::kPinned);
  return stored;
}

// Elements a row-major matrix of `rows`×`cols` with leading dimension `ld` spans.
size_t matrix_extent(size_t rows, size_t cols, size_t ld) { return rows == 0 ? 0 : (rows - 1) * ld + cols; }

template <typename T>
void check_operand(const char* routine, const char* which, const Tensor<T>& tensor, size_t rows, size_t cols,
                   size_t ld, size_t stride, size_t batch) {
  if (tensor.empty()) fail("{}: matrix {} is an empty tensor", routine, which);
  if (ld < cols) fail("{}: leading dimension of {} is {}, less than its {} columns", routine, which, ld, cols);
  const size_t needed = (batch - 1) * stride + matrix_extent(rows, cols, ld);
  if (needed > tensor.numel())
    fail("{}: matrix {} ({}×{}, ld {}, batch {}, stride {}) needs {} elements, tensor {} has {}", routine, which, rows,
         cols, ld, batch, stride, needed, shape_string(tensor.shape()), tensor.numel());
}

clblast::Transpose to_clblast(Transpose t) { return t == Transpose::kYes ? clblast::Transpose::kYes : clblast::Transpose::kNo; }

template <typename T>
const char* routine_name(bool batched) {
  if (std::is_same_v<T, double>) return batched ? "CLBlast DgemmStridedBatched" : "CLBlast Dgemm";
  return batched ? "CLBlast SgemmStridedBatched" : "CLBlast Sgemm";
}

// The host GEMM's threads: one per compute unit of the CPU device (or $OPENBLAS_NUM_THREADS), in a
// pool that sleeps between products. OpenBLAS itself runs single-threaded in each of them: its own
// threads spin in sched_yield for a while after every call, on the cores the device's kernels need
// next (measured: a quarter of a demo step's CPU time).
WorkerPool& host_threads(Context& context) {
  static std::once_flag once;
  static std::unique_ptr<WorkerPool> pool;
  std::call_once(once, [&] {
    const char* env = std::getenv("OPENBLAS_NUM_THREADS");
    const int threads = env && std::atoi(env) > 0 ? std::atoi(env) : std::max<int>(1, int(context.info().compute_units));
    openblas_set_num_threads(1);
    pool = std::make_unique<WorkerPool>(size_t(threads));
  });
  return *pool;
}

// Below this many multiply-adds a product runs on the calling thread alone (waking the pool costs more).
constexpr double kHostParallelWork = 1 << 18;

// One row-major product, C (m x n) = alpha op(A) op(B) + beta C, on the host BLAS.
template <typename T>
void host_blas(bool ta, bool tb, size_t m, size_t n, size_t k, T alpha, const T* a, size_t lda, const T* b, size_t ldb,
               T beta, T* c, size_t ldc) {
  const auto op_a = ta ? CblasTrans : CblasNoTrans, op_b = tb ? CblasTrans : CblasNoTrans;
  if constexpr (std::is_same_v<T, float>)
    cblas_sgemm(CblasRowMajor, op_a, op_b, int(m), int(n), int(k), alpha, a, int(lda), b, int(ldb), beta, c, int(ldc));
  else
    cblas_dgemm(CblasRowMajor, op_a, op_b, int(m), int(n), int(k), alpha, a, int(lda), b, int(ldb), beta, c, int(ldc));
}

// The products of a batch split over the pool in a way fixed by the shapes and the thread count, so
// results repeat bit for bit: whole products per thread when the batch has enough of them, else each
// product's C cut into bands along its longer side (columns in multiples of 16, rows of 4), each
// band one single-threaded BLAS call.
template <typename T>
void host_products(WorkerPool& pool, bool ta, bool tb, size_t m, size_t n, size_t k, T alpha, const T* a, size_t lda,
                   size_t stride_a, const T* b, size_t ldb, size_t stride_b, T beta, T* c, size_t ldc, size_t stride_c,
                   size_t batch) {
  const size_t threads = pool.threads();
  if (threads == 1 || double(m) * double(n) * double(k) * double(batch) < kHostParallelWork) {
    for (size_t i = 0; i < batch; ++i)
      host_blas(ta, tb, m, n, k, alpha, a + i * stride_a, lda, b + i * stride_b, ldb, beta, c + i * stride_c, ldc);
    return;
  }
  if (batch >= threads) {
    pool.run(threads, [&](size_t part) {
      for (size_t i = batch * part / threads; i < batch * (part + 1) / threads; ++i)
        host_blas(ta, tb, m, n, k, alpha, a + i * stride_a, lda, b + i * stride_b, ldb, beta, c + i * stride_c, ldc);
    });
    return;
  }
  const bool by_columns = n >= m;
  const size_t extent = by_columns ? n : m, quantum = by_columns ? 16 : 4;
  const size_t units = (extent + quantum - 1) / quantum;
  const size_t parts = std::min(threads, units);
  for (size_t i = 0; i < batch; ++i) {
    const T* ai = a + i * stride_a;
    const T* bi = b + i * stride_b;
    T* ci = c + i * stride_c;
    pool.run(parts, [&](size_t part) {
      const size_t begin = std::min(extent, units * part / parts * quantum);
      const size_t end = std::min(extent, units * (part + 1) / parts * quantum);
      if (begin == end) return;
      if (by_columns)  // columns begin..end of op(B) and C
        host_blas(ta, tb, m, end - begin, k, alpha, ai, lda, bi + (tb ? begin * ldb : begin), ldb, beta, ci + begin, ldc);
      else  // rows begin..end of op(A) and C
        host_blas(ta, tb, end - begin, n, k, alpha, ai + (ta ? begin : begin * lda), lda, bi, ldb, beta,
                  ci + begin * ldc, ldc);
    });
  }
}

template <typename T>
void host_gemm(bool ta, bool tb, size_t m, size_t n, size_t k, T alpha, const Tensor<T>& a, size_t lda, size_t stride_a,
               size_t a_extent, const Tensor<T>& b, size_t ldb, size_t stride_b, size_t b_extent, T beta, Tensor<T>& c,
               size_t ldc, size_t stride_c, size_t c_extent, size_t batch) {
  Context& context = c.context();
  WorkerPool& pool = host_threads(context);
  cl::CommandQueue& queue = context.queue();
  // Blocking maps: the in-order queue's earlier kernels have finished when they return.
  auto map = [&](const Tensor<T>& t, size_t extent, cl_map_flags flags) {
    return static_cast<T*>(
        queue.enqueueMapBuffer(t.buffer(), CL_TRUE, flags, t.offset() * sizeof(T), extent * sizeof(T)));
  };
  // Unmapped whatever happens, so no later kernel runs on a mapped buffer.
  struct Mapped {
    cl::CommandQueue* queue;
    const cl::Buffer* buffer;
    T* pointer = nullptr;
    ~Mapped() {
      try {
        if (pointer) queue->enqueueUnmapMemObject(*buffer, pointer);
      } catch (const cl::Error&) {  // a destructor must not throw; the queue reports the failure at its next use
      }
    }
  };
  Mapped mc{&queue, &c.buffer()}, ma{&queue, &a.buffer()}, mb{&queue, &b.buffer()};
  try {
    mc.pointer = map(c, c_extent, beta == T(0) ? CL_MAP_WRITE : CL_MAP_READ | CL_MAP_WRITE);
    ma.pointer = map(a, a_extent, CL_MAP_READ);
    mb.pointer = map(b, b_extent, CL_MAP_READ);
  } catch (const cl::Error& error) {
    fail("host GEMM (m={}, n={}, k={}) on '{}': mapping an operand failed: {}", m, n, k, context.info().name,
         describe(error));
  }
  T* pc = mc.pointer;
  const T* pa = ma.pointer;
  const T* pb = mb.pointer;
  host_products(pool, ta, tb, m, n, k, alpha, pa, lda, stride_a, pb, ldb, stride_b, beta, pc, ldc, stride_c, batch);
}
}  // namespace

GemmBackend parse_gemm_backend(const std::string& name) {
  if (name == "auto") return GemmBackend::kAuto;
  if (name == "clblast") return GemmBackend::kClblast;
  if (name == "host") return GemmBackend::kHost;
  fail("GEMM backend '{}' is not one of: auto, clblast, host", name);
}

std::string gemm_backend_name(GemmBackend backend) {
  return backend == GemmBackend::kHost ? "host" : backend == GemmBackend::kClblast ? "clblast" : "auto";
}

void set_gemm_backend(Context& context, GemmBackend backend) {
  if (backend == GemmBackend::kHost && !context.info().is_cpu)
    fail("gemm.backend: host needs a CPU OpenCL device ('{}' is not one): its buffers are mapped into host memory",
         context.info().name);
  context.set_gemm_backend_setting(backend);
}

GemmBackend gemm_backend(Context& context) {
  GemmBackend chosen = context.gemm_backend_setting();
  if (const char* env = std::getenv("MAGICVO_GEMM_BACKEND"); env && *env) chosen = parse_gemm_backend(env);
  if (chosen == GemmBackend::kAuto) chosen = context.info().is_cpu ? GemmBackend::kHost : GemmBackend::kClblast;
  if (chosen == GemmBackend::kHost && !context.info().is_cpu)
    fail("MAGICVO_GEMM_BACKEND=host needs a CPU OpenCL device ('{}' is not one)", context.info().name);
  return chosen;
}

void set_gemm_tuning(Context& context, GemmTuning tuning) {
  std::lock_guard<std::mutex> lock(tuning_mutex);
  DeviceTuning& state = tuning_state(context);
  if (state.tuning != tuning) apply(context, state, tuning);
}

GemmTuning gemm_tuning(Context& context) {
  std::lock_guard<std::mutex> lock(tuning_mutex);
  return tuning_state(context).tuning;
}

std::string gemm_tuning_name(GemmTuning tuning) {
  return tuning == GemmTuning::kPinned ? "pinned PoCL-CPU parameters" : "CLBlast database";
}

// Products with few rows of C against a large transposed B (the Bi-LSTM's input projection and
// recurrence): kernels/skinny.cl reads B once, where a general GEMM pads the rows to its tiles and
// packs or re-reads B. MAGICVO_SKINNY_GEMM=0 turns it off, to compare.
constexpr size_t kSkinnyRows = 16;
constexpr double kSkinnyMinB = 1 << 20;  // elements of B
// Every column re-reads A, so A must stay in a core's cache: measured on PoCL, conv1's weight
// gradient at the demo's size (A = 16 x 61,440, 3.9 MB) took 18 ms here against OpenBLAS's 8.
constexpr double kSkinnyMaxABytes = 1 << 20;
constexpr size_t kSkinnyGroup = 8;       // items per column (1, 8 and 64 measured on PoCL: 8 best)

bool skinny_enabled() {
  const char* env = std::getenv("MAGICVO_SKINNY_GEMM");
  return !(env && std::string(env) == "0");
}

template <typename T>
void skinny_gemm_nt(size_t m, size_t n, size_t k, T alpha, const Tensor<T>& a, size_t lda, const Tensor<T>& b,
                    size_t ldb, T beta, Tensor<T>& c, size_t ldc) {
  Context& context = c.context();
  const size_t group = context.reduction_group(kSkinnyGroup);
  const std::string options = precision_options<T>() + " -DROWS=" + std::to_string(m) + " -DSKINNY_GROUP=" +
                              std::to_string(group) + context.item_walk_option();
  launch_in_groups(context, context.kernel("skinny", "skinny_nt", options), cl::NDRange(n * group), cl::NDRange(group),
                   as_int(n), as_int(k), alpha, beta, a, as_int(lda), b, as_int(ldb), c, as_int(ldc));
}

template <typename T>
void gemm_strided_batched(Transpose transpose_a, Transpose transpose_b, size_t m, size_t n, size_t k, T alpha,
                          const Tensor<T>& a, size_t lda, size_t stride_a, const Tensor<T>& b, size_t ldb,
                          size_t stride_b, T beta, Tensor<T>& c, size_t ldc, size_t stride_c, size_t batch) {
  const bool batched = batch != 1;
  const char* routine = routine_name<T>(batched);
  if (m == 0 || n == 0 || batch == 0) return;
  if (k == 0) fail("{}: k = 0 (an empty inner dimension) is not supported", routine);
  const bool ta = transpose_a == Transpose::kYes, tb = transpose_b == Transpose::kYes;
  check_operand(routine, "A", a, ta ? k : m, ta ? m : k, lda, stride_a, batch);
  check_operand(routine, "B", b, tb ? n : k, tb ? k : n, ldb, stride_b, batch);
  check_operand(routine, "C", c, m, n, ldc, stride_c, batch);
  Context& context = c.context();
  if (batch == 1 && !ta && tb && m <= kSkinnyRows && double(n) * double(k) >= kSkinnyMinB &&
      double(m) * double(k) * sizeof(T) <= kSkinnyMaxABytes && skinny_enabled()) {
    skinny_gemm_nt(m, n, k, alpha, a, lda, b, ldb, beta, c, ldc);
    return;
  }
  if (gemm_backend(context) == GemmBackend::kHost) {
    host_gemm(ta, tb, m, n, k, alpha, a, lda, stride_a, (batch - 1) * stride_a + matrix_extent(ta ? k : m, ta ? m : k, lda),
              b, ldb, stride_b, (batch - 1) * stride_b + matrix_extent(tb ? n : k, tb ? k : n, ldb), beta, c, ldc,
              stride_c, (batch - 1) * stride_c + matrix_extent(m, n, ldc), batch);
    return;
  }
  gemm_tuning(context);  // settles the device's parameters before its first GEMM
  cl_command_queue queue = context.queue()();
  clblast::StatusCode status;
  if (batched) {
    status = clblast::GemmStridedBatched<T>(clblast::Layout::kRowMajor, to_clblast(transpose_a),
                                            to_clblast(transpose_b), m, n, k, alpha, a.buffer()(), a.offset(), lda,
                                            stride_a, b.buffer()(), b.offset(), ldb, stride_b, beta, c.buffer()(),
                                            c.offset(), ldc, stride_c, batch, &queue, nullptr);
  } else {
    // CLBlast's temporary (padded and transposed operands) in the context's scratch buffer, not a
    // buffer of its own per call.
    size_t temp_bytes = 0;
    status = clblast::GemmTempBufferSize<T>(clblast::Layout::kRowMajor, to_clblast(transpose_a),
                                            to_clblast(transpose_b), m, n, k, a.offset(), lda, b.offset(), ldb,
                                            c.offset(), ldc, &queue, temp_bytes);
    if (status == clblast::StatusCode::kSuccess)
      status = clblast::Gemm<T>(clblast::Layout::kRowMajor, to_clblast(transpose_a), to_clblast(transpose_b), m, n, k,
                                alpha, a.buffer()(), a.offset(), lda, b.buffer()(), b.offset(), ldb, beta,
                                c.buffer()(), c.offset(), ldc, &queue, nullptr,
                                temp_bytes > 0 ? context.scratch(temp_bytes)() : nullptr);
  }
  if (status != clblast::StatusCode::kSuccess)
    fail("{} (m={}, n={}, k={}, transA={}, transB={}, batch={}) on '{}' failed: {} ({})", routine, m, n, k, ta, tb,
         batch, context.info().name, clblast_status_name(static_cast<int>(status)), static_cast<int>(status));
}

template <typename T>
void gemm(Transpose transpose_a, Transpose transpose_b, size_t m, size_t n, size_t k, T alpha, const Tensor<T>& a,
          size_t lda, const Tensor<T>& b, size_t ldb, T beta, Tensor<T>& c, size_t ldc) {
  gemm_strided_batched(transpose_a, transpose_b, m, n, k, alpha, a, lda, 0, b, ldb, 0, beta, c, ldc, 0, 1);
}

#define MAGICVO_INSTANTIATE_GEMM(T)                                                                                 \
  template void gemm<T>(Transpose, Transpose, size_t, size_t, size_t, T, const Tensor<T>&, size_t, const Tensor<T>&, \
                        size_t, T, Tensor<T>&, size_t);                                                              \
  template void gemm_strided_batched<T>(Transpose, Transpose, size_t, size_t, size_t, T, const Tensor<T>&, size_t,   \
                                        size_t, const Tensor<T>&, size_t, size_t, T, Tensor<T>&, size_t, size_t,     \
                                        size_t);
MAGICVO_INSTANTIATE_GEMM(float)
MAGICVO_INSTANTIATE_GEMM(double)
#undef MAGICVO_INSTANTIATE_GEMM

}  // namespace magicvo
