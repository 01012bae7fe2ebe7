// The host backend's skinny products (blas/host_skinny.hpp) on host memory, against an Eigen
// reference in double within the dot-product bound of tests/test_gemm.cpp:
//   |error| <= (k + 2) * eps * (|alpha| * sum_p |a_ip * b_pj| + |beta| * |c_ij|).
// Every row count 1..16 (each its own register blocking), tails in k and n (not whole vectors,
// not whole register blocks or passes), padded leading dimensions; beta = 0 over NaNs; and the
// same bits on any number of threads. The routines need AVX2 and FMA (every x86 CPU since 2013):
// where they are missing the test fails, as CI's rule for a test that cannot run says.
#include <gtest/gtest.h>

#include <Eigen/Dense>
#include <cmath>
#include <cstring>
#include <limits>

#include "blas/host_skinny.hpp"
#include "core/error.hpp"
#include "test_support.hpp"

namespace magicvo {
namespace {

using RowMatrix = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;

template <typename T>
RowMatrix stored(const std::vector<T>& flat, size_t rows, size_t cols, size_t ld) {
  RowMatrix out(rows, cols);
  for (size_t r = 0; r < rows; ++r)
    for (size_t c = 0; c < cols; ++c) out(r, c) = flat[r * ld + c];
  return out;
}

struct Operands {
  size_t m, n, k, lda, ldb, ldc;
  bool transpose_b;
};

void product(WorkerPool& pool, size_t parts, const Operands& o, float alpha, const std::vector<float>& a,
             const std::vector<float>& b, float beta, std::vector<float>& c) {
  if (o.transpose_b)
    host_skinny_nt(pool, parts, o.m, o.n, o.k, alpha, a.data(), o.lda, b.data(), o.ldb, beta, c.data(), o.ldc);
  else
    host_skinny_nn(pool, parts, o.m, o.n, o.k, alpha, a.data(), o.lda, b.data(), o.ldb, beta, c.data(), o.ldc);
}

// The largest error over its bound, with C's padding checked untouched.
template <typename T>
double error_over_bound(WorkerPool& pool, const Operands& o, T alpha, T beta, uint32_t seed) {
  const size_t b_rows = o.transpose_b ? o.n : o.k, b_cols = o.transpose_b ? o.k : o.n;
  const auto a = testing::random_values<T>(o.m * o.lda, seed);
  const auto b = testing::random_values<T>(b_rows * o.ldb, seed + 1);
  auto c = testing::random_values<T>(o.m * o.ldc, seed + 2);
  const auto c_before = c;
  if (beta == T(0))  // C is not read: NaNs must not reach the result
    for (size_t i = 0; i < o.m; ++i)
      for (size_t j = 0; j < o.n; ++j) c[i * o.ldc + j] = std::numeric_limits<T>::quiet_NaN();
  product(pool, pool.threads(), o, alpha, a, b, beta, c);
  const RowMatrix op_a = stored(a, o.m, o.k, o.lda);
  RowMatrix op_b = stored(b, b_rows, b_cols, o.ldb);
  if (o.transpose_b) op_b.transposeInPlace();
  const RowMatrix c0 = stored(c_before, o.m, o.n, o.ldc);
  const RowMatrix expected = double(alpha) * op_a * op_b + double(beta) * c0;
  const RowMatrix magnitude =
      std::abs(double(alpha)) * (op_a.cwiseAbs() * op_b.cwiseAbs()) + std::abs(double(beta)) * c0.cwiseAbs();
  const double eps = std::numeric_limits<T>::epsilon() / 2;
  double worst = 0;
  for (size_t i = 0; i < o.m; ++i) {
    for (size_t j = 0; j < o.n; ++j) {
      const double got = c[i * o.ldc + j];
      const double bound = (o.k + 2) * eps * magnitude(i, j) + std::numeric_limits<T>::min();
      worst = std::max(worst, std::isfinite(got) ? std::abs(got - expected(i, j)) / bound
                                                 : std::numeric_limits<double>::infinity());
    }
    for (size_t j = o.n; j < o.ldc; ++j) EXPECT_EQ(c[i * o.ldc + j], c_before[i * o.ldc + j]) << "padding of C row " << i;
  }
  return worst;
}

template <typename T>
void check_every_row_count(WorkerPool& pool) {
  for (bool transpose_b : {true, false})
    for (size_t m = 1; m <= kHostSkinnyRows; ++m) {
      // NT: 39 rows of B (not whole blocks of 4 or 2), k = 77 (vectors of 16 or 8 and a tail).
      // NN: 87 columns (groups of 4 vectors, single vectors, a tail), k = 9 (passes of 4 and one row).
      const size_t n = transpose_b ? 39 : 87, k = transpose_b ? 77 : 9;
      const Operands o{m, n, k, k + 3, (transpose_b ? k : n) + 5, n + 2, transpose_b};
      for (const auto& [alpha, beta] : {std::pair{T(1), T(0)}, std::pair{T(-0.75), T(1)}, std::pair{T(2), T(-0.5)}})
        EXPECT_LE(error_over_bound<T>(pool, o, alpha, beta, uint32_t(31 + m)), 1.0)
            << (transpose_b ? "nt " : "nn ") << m << "x" << n << "x" << k << " alpha " << alpha << " beta " << beta;
    }
}

TEST(HostSkinny, EveryRowCountMatchesTheReference) {
  ASSERT_TRUE(host_skinny_available()) << "this CPU has no AVX2 with FMA: the host skinny products cannot run";
  WorkerPool pool(2);
  check_every_row_count<float>(pool);
}

// Threads split C's columns and each element is one thread's fixed-order sum: 1, 2 and 3 threads
// give the same bits, at the LSTM's row count and at the largest.
TEST(HostSkinny, TheSameBitsOnAnyNumberOfThreads) {
  ASSERT_TRUE(host_skinny_available()) << "this CPU has no AVX2 with FMA: the host skinny products cannot run";
  WorkerPool one(1), two(2), three(3);
  for (bool transpose_b : {true, false})
    for (size_t m : {size_t(6), kHostSkinnyRows}) {
      const size_t n = 1003, k = 301;
      const Operands o{m, n, k, k, transpose_b ? k : n, n, transpose_b};
      const auto a = testing::random_values<float>(m * k, 7);
      const auto b = testing::random_values<float>(n * k, 8);
      const auto c0 = testing::random_values<float>(m * n, 9);
      std::vector<std::vector<float>> results;
      for (WorkerPool* pool : {&one, &two, &three}) {
        auto c = c0;
        product(*pool, pool->threads(), o, 0.5f, a, b, 1.0f, c);
        results.push_back(c);
      }
      EXPECT_EQ(std::memcmp(results[0].data(), results[1].data(), results[0].size() * sizeof(float)), 0)
          << (transpose_b ? "nt" : "nn") << " m " << m << ": 1 and 2 threads differ";
      EXPECT_EQ(std::memcmp(results[0].data(), results[2].data(), results[0].size() * sizeof(float)), 0)
          << (transpose_b ? "nt" : "nn") << " m " << m << ": 1 and 3 threads differ";
    }
}

TEST(HostSkinny, MoreRowsThanItHandlesIsAnError) {
  WorkerPool pool(1);
  std::vector<float> a(17 * 4), b(4 * 4), c(17 * 4);
  const std::string error = testing::error_of([&] {
    host_skinny_nn(pool, 1, 17, 4, 4, 1.0f, a.data(), 4, b.data(), 4, 0.0f, c.data(), 4);
  });
  EXPECT_NE(error.find("17 rows of C, 1 to 16 supported"), std::string::npos) << error;
}

}  // namespace
}  // namespace magicvo
