// The host GEMM backend for CPU devices: the operands mapped into host memory, then OpenBLAS (one
// thread in each of a pool's workers, the product split by rows) or the host skinny products.
#include <cblas.h>

#include <algorithm>
#include <memory>
#include <string>
#include <type_traits>

#include "blas/gemm.hpp"
#include "blas/gemm_backends.hpp"
#include "blas/host_skinny.hpp"
#include "core/error.hpp"
#include "core/runtime_options.hpp"
#include "core/worker_pool.hpp"

namespace magicvo {

namespace {

// The host GEMM's threads: one per compute unit of the CPU device (or $OPENBLAS_NUM_THREADS), in a
// pool that sleeps between products, kept by the context (one pool per context). OpenBLAS itself runs single-threaded in each of them: its own
// threads spin in sched_yield for a while after every call, on the cores the device's kernels need
// next (measured: a quarter of a demo step's CPU time).
WorkerPool& host_threads(Context& context) {
  return context.attached<WorkerPool>([&] {
    const int threads = runtime_options().host_gemm_threads > 0 ? runtime_options().host_gemm_threads
                                                                : std::max<int>(1, int(context.info().compute_units));
    openblas_set_num_threads(1);
    return std::make_unique<WorkerPool>(size_t(threads));
  });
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

}  // namespace

namespace blas_detail {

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
    // C is only written when beta is 0, but where writes_whole_buffers() (Oclgrind) a map for writing
    // alone replaces the buffer's shadow by one of the mapped part's size, so C is mapped for both.
    const bool write_only = beta == T(0) && !context.writes_whole_buffers();
    mc.pointer = map(c, c_extent, write_only ? CL_MAP_WRITE : CL_MAP_READ | CL_MAP_WRITE);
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

template void host_gemm<float>(bool, bool, size_t, size_t, size_t, float, const Tensor<float>&, size_t, size_t, size_t,
                               const Tensor<float>&, size_t, size_t, size_t, float, Tensor<float>&, size_t, size_t,
                               size_t, size_t);
template void host_gemm<double>(bool, bool, size_t, size_t, size_t, double, const Tensor<double>&, size_t, size_t,
                                size_t, const Tensor<double>&, size_t, size_t, size_t, double, Tensor<double>&, size_t,
                                size_t, size_t, size_t);

}  // namespace blas_detail

std::string host_code_paths() {
  std::string config = openblas_get_config();
  if (const size_t space = config.find(' ', config.find(' ') + 1); space != std::string::npos) config.resize(space);
  return fmt::format("{} ({} kernels), skinny products {}", config, openblas_get_corename(), host_skinny_isa());
}

}  // namespace magicvo
