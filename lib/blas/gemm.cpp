#include "blas/gemm.hpp"

#include "blas/gemm_tuning.hpp"
#include "blas/host_skinny.hpp"

#include <cblas.h>
#include <clblast.h>

#include <algorithm>
#include <chrono>
#include <cstdlib>
#include <memory>
#include <optional>
#include <mutex>
#include <map>
#include <vector>
#include <unordered_map>

#include "core/runtime_options.hpp"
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

bool defaults_requested() { return runtime_options().gemm_defaults; }

// Hand-picked Xgemm parameters for PoCL on x86 CPUs (`magicvo bench gemm` prints them against the
// database's fallback, side by side; about 4-5x on the encoder's shapes on two cores).
const std::unordered_map<std::string, size_t> kPoclXgemm = {
    {"GEMMK", 0}, {"KREG", 1}, {"KWG", 32}, {"KWI", 2},  {"MDIMA", 8}, {"MDIMC", 8}, {"MWG", 64}, {"NDIMB", 8},
    {"NDIMC", 8}, {"NWG", 64}, {"SA", 1},   {"SB", 1},   {"STRM", 0},  {"STRN", 0},  {"VWM", 8},  {"VWN", 8}};

// The kernels whose parameters a GEMM depends on: the indirect kernel, the direct one, and the
// routine's switch between them (XGEMM_MIN_INDIRECT_SIZE: products below its cube run direct).
const char* const kGemmKernels[] = {"Xgemm", "XgemmDirect", "GemmRoutine"};
// Indirect always (0) or direct always (its cube, 2^63, exceeds any product's m·n·k).
constexpr size_t kAlwaysIndirect = 0, kAlwaysDirect = size_t(1) << 21;

using Parameters = std::unordered_map<std::string, size_t>;

// What float32 products run: the two kernels' parameters and the routine's switch between them.
struct GemmState {
  Parameters xgemm, direct;
  size_t min_indirect = 0;
  bool operator==(const GemmState& o) const {
    return xgemm == o.xgemm && direct == o.direct && min_indirect == o.min_indirect;
  }
};

// CLBlast's rule (Xgemm::UseDirectKernel): direct when m·n·k is below the cube of the threshold.
bool runs_direct(const GemmShape& shape, size_t min_indirect) {
  const auto cube = static_cast<unsigned long long>(min_indirect) * min_indirect * min_indirect;
  return static_cast<unsigned long long>(shape.m) * shape.n * shape.k < cube;
}

// Brings `state` to what a product of `shape` needs to run `choice` (nullopt: the default
// kernel for the shape, with its default parameters), changing as little as it can: each change
// is a clblast::OverrideParameters, about a millisecond on PoCL. Returns the kernels changed.
std::vector<const char*> steer(GemmState& state, const GemmState& defaults, const GemmShape& shape,
                               const std::optional<GemmKernelChoice>& choice) {
  std::vector<const char*> changed;
  const bool direct = choice ? choice->kernel == "XgemmDirect" : runs_direct(shape, defaults.min_indirect);
  const Parameters wanted = choice ? Parameters(choice->parameters.begin(), choice->parameters.end())
                                   : (direct ? defaults.direct : defaults.xgemm);
  Parameters& slot = direct ? state.direct : state.xgemm;
  if (slot != wanted) {
    slot = wanted;
    changed.push_back(direct ? "XgemmDirect" : "Xgemm");
  }
  if (runs_direct(shape, state.min_indirect) != direct) {
    state.min_indirect = !choice ? defaults.min_indirect : direct ? kAlwaysDirect : kAlwaysIndirect;
    changed.push_back("GemmRoutine");
  }
  return changed;
}

struct DeviceTuning {
  GemmTuning tuning = GemmTuning::kDatabase;
  // The database's parameters per precision and kernel, read before the first override so they can be restored.
  std::map<std::pair<int, std::string>, Parameters> database;
  // From the tuning file (float32 only); the float32 state without tuning, and the one in force.
  std::map<GemmShapeClass, GemmKernelChoice> tuned;
  GemmState defaults, current;
  bool trial = false;  // a GemmTrial holds the device: per-call selection is off
};

std::mutex tuning_mutex;
std::map<cl_device_id, DeviceTuning> tunings;
GemmShapeRecording* recording = nullptr;  // under tuning_mutex

std::vector<clblast::Precision> precisions_of(Context& context) {
  if (context.has_fp64()) return {clblast::Precision::kSingle, clblast::Precision::kDouble};
  return {clblast::Precision::kSingle};
}

void check_status(clblast::StatusCode status, const char* call, const std::string& kernel, Context& context) {
  if (status != clblast::StatusCode::kSuccess)
    fail("CLBlast {}({}) on '{}' failed: {}", call, kernel, context.info().name,
         clblast_status_name(static_cast<int>(status)));
}

void override_kernel(Context& context, clblast::Precision precision, const std::string& kernel, const Parameters& values) {
  check_status(clblast::OverrideParameters(context.device()(), kernel, precision, values), "OverrideParameters", kernel,
               context);
}

// The parameters a precision's GEMMs use by default: the pinned Xgemm set in kPinned mode (and in
// kTuned mode, for classes without an entry, on the devices that pin), else the database's.
Parameters default_parameters(const DeviceTuning& state, clblast::Precision precision, const std::string& kernel,
                              bool pinned) {
  if (pinned && kernel == "Xgemm") return kPoclXgemm;
  return state.database.at({static_cast<int>(precision), kernel});
}

bool pins_by_default(Context& context) { return !defaults_requested() && is_pocl_cpu(context.info()); }

// Hands the float32 state's `kernel` to CLBlast.
void override_single(Context& context, DeviceTuning& state, const std::string& kernel) {
  const auto single = clblast::Precision::kSingle;
  if (kernel == "Xgemm") return override_kernel(context, single, kernel, state.current.xgemm);
  if (kernel == "XgemmDirect") return override_kernel(context, single, kernel, state.current.direct);
  Parameters routine = state.database.at({static_cast<int>(single), "GemmRoutine"});
  routine["XGEMM_MIN_INDIRECT_SIZE"] = state.current.min_indirect;
  override_kernel(context, single, kernel, routine);
}

void apply(Context& context, DeviceTuning& state, GemmTuning tuning) {
  const bool pinned = tuning == GemmTuning::kPinned || (tuning == GemmTuning::kTuned && pins_by_default(context));
  for (auto precision : precisions_of(context))
    for (const std::string kernel : kGemmKernels)
      override_kernel(context, precision, kernel, default_parameters(state, precision, kernel, pinned));
  const auto single = static_cast<int>(clblast::Precision::kSingle);
  state.defaults = {default_parameters(state, clblast::Precision::kSingle, "Xgemm", pinned),
                    state.database.at({single, "XgemmDirect"}),
                    state.database.at({single, "GemmRoutine"}).at("XGEMM_MIN_INDIRECT_SIZE")};
  state.current = state.defaults;
  state.tuning = tuning;
}

// The tuning file's entry for the device, if any (a broken file throws, naming it).
std::map<GemmShapeClass, GemmKernelChoice> tuned_classes(Context& context) {
  std::map<GemmShapeClass, GemmKernelChoice> classes;
  if (defaults_requested()) return classes;
  for (const auto& entry : read_gemm_tuning(gemm_tuning_file()))
    if (entry.matches(context.info()))
      for (const auto& tuned : entry.classes) classes[tuned.shape_class] = tuned.choice;
  return classes;
}

// The device's tuning state, set up on first use with the rule in gemm.hpp.
DeviceTuning& tuning_state(Context& context) {
  const cl_device_id id = context.device()();
  auto found = tunings.find(id);
  if (found != tunings.end()) return found->second;
  DeviceTuning state;
  for (auto precision : precisions_of(context))
    for (const std::string kernel : kGemmKernels) {
      auto& parameters = state.database[{static_cast<int>(precision), kernel}];
      check_status(clblast::RetrieveParameters(id, kernel, precision, parameters), "RetrieveParameters", kernel,
                   context);
    }
  state.tuned = tuned_classes(context);
  DeviceTuning& stored = tunings.emplace(id, std::move(state)).first->second;
  apply(context, stored, !stored.tuned.empty() ? GemmTuning::kTuned : default_gemm_tuning(context));
  return stored;
}

std::optional<GemmKernelChoice> choice_for(const std::map<GemmShapeClass, GemmKernelChoice>& table,
                                           const GemmShape& shape) {
  const auto found = table.find(shape_class(shape));
  if (found == table.end()) return std::nullopt;
  return found->second;
}

// Before a CLBlast GEMM: recorded if a recording runs; in kTuned mode, a float32 product gets its
// class's set (or the default) if that is not the one in force.
void select_for(Context& context, const GemmShape& shape) {
  std::lock_guard<std::mutex> lock(tuning_mutex);
  if (recording) recording->add(shape);
  DeviceTuning& state = tuning_state(context);
  if (state.tuning != GemmTuning::kTuned || state.trial || shape.is_double) return;
  for (const char* kernel : steer(state.current, state.defaults, shape, choice_for(state.tuned, shape)))
    override_single(context, state, kernel);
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
    const int threads = runtime_options().host_gemm_threads > 0 ? runtime_options().host_gemm_threads
                                                                : std::max<int>(1, int(context.info().compute_units));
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

// Products with few rows of C against a large B (the Bi-LSTM's input projection, recurrence and
// input gradient) read B once in a skinny product, where a general GEMM pads the rows to its tiles
// and packs or re-reads B: on the host backend blas/host_skinny.hpp (float32, B transposed or not),
// on CLBlast's devices kernels/skinny.cl (B transposed). MAGICVO_SKINNY_GEMM=0 turns them off, to compare.
enum class Skinny { kNone, kNt, kNn };
constexpr double kSkinnyMinB = 1 << 20;  // elements of B
// In the transposed form every column re-reads all of A, so A must stay in a core's cache: measured
// on PoCL, conv1's weight gradient at the demo's size (A = 16 x 61,440, 3.9 MB) took 18 ms here
// against OpenBLAS's 8.
constexpr double kSkinnyMaxABytes = 1 << 20;

// Read once: the rule runs on every GEMM call.
bool skinny_enabled() {
  static const bool enabled = runtime_options().skinny_gemm;
  return enabled;
}

// At most kHostSkinnyRows rows of C: the host products' limit, and the ROWS kernels/skinny.cl is built for.
Skinny skinny_form(bool ta, bool tb, size_t m, size_t n, size_t k, size_t batch, size_t element_bytes) {
  if (batch != 1 || ta || m > kHostSkinnyRows || double(n) * double(k) < kSkinnyMinB || !skinny_enabled())
    return Skinny::kNone;
  if (!tb) return Skinny::kNn;
  return double(m) * double(k) * double(element_bytes) <= kSkinnyMaxABytes ? Skinny::kNt : Skinny::kNone;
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
  if constexpr (std::is_same_v<T, float>) {
    const size_t parts = double(m) * double(n) * double(k) < kHostParallelWork ? 1 : pool.threads();
    const Skinny form = host_skinny_available() ? skinny_form(ta, tb, m, n, k, batch, sizeof(T)) : Skinny::kNone;
    if (form == Skinny::kNt) return host_skinny_nt(pool, parts, m, n, k, alpha, pa, lda, pb, ldb, beta, pc, ldc);
    if (form == Skinny::kNn) return host_skinny_nn(pool, parts, m, n, k, alpha, pa, lda, pb, ldb, beta, pc, ldc);
  }
  host_products(pool, ta, tb, m, n, k, alpha, pa, lda, stride_a, pb, ldb, stride_b, beta, pc, ldc, stride_c, batch);
}
}  // namespace

std::string host_code_paths() {
  std::string config = openblas_get_config();
  if (const size_t space = config.find(' ', config.find(' ') + 1); space != std::string::npos) config.resize(space);
  return fmt::format("{} ({} kernels), skinny products {}", config, openblas_get_corename(), host_skinny_isa());
}

void set_gemm_backend(Context& context, GemmBackend backend) {
  if (backend == GemmBackend::kHost && !context.info().is_cpu)
    fail("gemm.backend: host needs a CPU OpenCL device ('{}' is not one): its buffers are mapped into host memory",
         context.info().name);
  context.set_gemm_backend_setting(backend);
}

GemmBackend gemm_backend(Context& context) {
  GemmBackend chosen = context.gemm_backend_setting();
  if (const std::string& forced = runtime_options().gemm_backend; !forced.empty())
    chosen = parse_enum<GemmBackend>(forced, "MAGICVO_GEMM_BACKEND");
  if (chosen == GemmBackend::kAuto) chosen = context.info().is_cpu ? GemmBackend::kHost : GemmBackend::kClblast;
  if (chosen == GemmBackend::kHost && !context.info().is_cpu)
    fail("MAGICVO_GEMM_BACKEND=host needs a CPU OpenCL device ('{}' is not one)", context.info().name);
  return chosen;
}

void set_gemm_tuning(Context& context, GemmTuning tuning) {
  std::lock_guard<std::mutex> lock(tuning_mutex);
  DeviceTuning& state = tuning_state(context);
  if (tuning == GemmTuning::kTuned && state.tuned.empty())
    fail("no tuned GEMM parameters for '{}' in {} (`magicvo tune` finds them)", context.info().name, gemm_tuning_file());
  if (state.tuning != tuning || !(state.current == state.defaults)) apply(context, state, tuning);
}

GemmTuning gemm_tuning(Context& context) {
  std::lock_guard<std::mutex> lock(tuning_mutex);
  return tuning_state(context).tuning;
}

GemmTuning default_gemm_tuning(Context& context) {
  return pins_by_default(context) ? GemmTuning::kPinned : GemmTuning::kDatabase;
}

std::string gemm_tuning_name(GemmTuning tuning) {
  switch (tuning) {
    case GemmTuning::kPinned: return "pinned PoCL-CPU parameters";
    case GemmTuning::kTuned: return "tuned parameters (" + gemm_tuning_file() + ")";
    case GemmTuning::kDatabase: break;
  }
  return "CLBlast database";
}

void reload_gemm_tuning(Context& context) {
  std::lock_guard<std::mutex> lock(tuning_mutex);
  DeviceTuning& state = tuning_state(context);
  state.tuned = tuned_classes(context);
  apply(context, state, !state.tuned.empty() ? GemmTuning::kTuned : default_gemm_tuning(context));
}

GemmTrial::GemmTrial(Context& context, const GemmKernelChoice* choice) : context_(context) {
  std::lock_guard<std::mutex> lock(tuning_mutex);
  DeviceTuning& state = tuning_state(context);
  if (state.trial) fail("GemmTrial on '{}': a trial is already running", context.info().name);
  state.current = state.defaults;
  if (choice && choice->kernel == "Xgemm") state.current.xgemm = Parameters(choice->parameters.begin(), choice->parameters.end());
  if (choice && choice->kernel == "XgemmDirect") state.current.direct = Parameters(choice->parameters.begin(), choice->parameters.end());
  if (choice) state.current.min_indirect = choice->kernel == "Xgemm" ? kAlwaysIndirect : kAlwaysDirect;
  for (const std::string kernel : kGemmKernels) override_single(context, state, kernel);
  state.trial = true;
}

GemmTrial::~GemmTrial() {
  std::lock_guard<std::mutex> lock(tuning_mutex);
  DeviceTuning& state = tunings.at(context_.device()());
  state.trial = false;
  try {
    apply(context_, state, state.tuning);
  } catch (const std::exception&) {  // a destructor must not throw; the next GEMM's override reports it
  }
}

size_t gemm_overrides_per_step(Context& context, const std::vector<GemmShape>& sequence,
                               const std::map<GemmShapeClass, GemmKernelChoice>& table) {
  std::lock_guard<std::mutex> lock(tuning_mutex);
  const DeviceTuning& state = tuning_state(context);
  GemmState current = state.defaults;
  size_t overrides = 0;
  for (int pass = 0; pass < 2; ++pass)  // the second pass is the steady state of step after step
    for (const auto& shape : sequence)
      if (!shape.is_double) {
        const size_t changed = steer(current, state.defaults, shape, choice_for(table, shape)).size();
        if (pass == 1) overrides += changed;
      }
  return overrides;
}

double gemm_override_seconds(Context& context) {
  std::lock_guard<std::mutex> lock(tuning_mutex);
  DeviceTuning& state = tuning_state(context);
  std::vector<double> times;
  for (int i = 0; i < 5; ++i) {
    const auto start = std::chrono::steady_clock::now();
    override_single(context, state, "Xgemm");
    times.push_back(std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count());
  }
  std::sort(times.begin(), times.end());
  return times[times.size() / 2];
}

GemmShapeRecording::GemmShapeRecording() {
  std::lock_guard<std::mutex> lock(tuning_mutex);
  if (recording) fail("GemmShapeRecording: a recording is already running");
  recording = this;
}

GemmShapeRecording::~GemmShapeRecording() {
  std::lock_guard<std::mutex> lock(tuning_mutex);
  recording = nullptr;
}

constexpr size_t kSkinnyGroup = 8;  // items per column of kernels/skinny.cl (1, 8 and 64 measured on PoCL: 8 best)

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
  if (gemm_backend(context) == GemmBackend::kHost) {
    host_gemm(ta, tb, m, n, k, alpha, a, lda, stride_a, (batch - 1) * stride_a + matrix_extent(ta ? k : m, ta ? m : k, lda),
              b, ldb, stride_b, (batch - 1) * stride_b + matrix_extent(tb ? n : k, tb ? k : n, ldb), beta, c, ldc,
              stride_c, (batch - 1) * stride_c + matrix_extent(m, n, ldc), batch);
    return;
  }
  if (skinny_form(ta, tb, m, n, k, batch, sizeof(T)) == Skinny::kNt) return skinny_gemm_nt(m, n, k, alpha, a, lda, b, ldb, beta, c, ldc);
  select_for(context, GemmShape{ta, tb, m, n, k, batch, std::is_same_v<T, double>});  // the parameters it runs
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
