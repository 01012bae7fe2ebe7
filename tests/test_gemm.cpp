// CLBlast GEMM through blas/gemm.hpp against an Eigen reference computed in double precision.
//
// Tolerance: each element of C may differ from the exact result by at most
//   (k + 2) * eps * (|alpha| * sum_p |a_ip * b_pj| + |beta| * |c_ij|),
// the classical forward-error bound of a length-k dot product in precision eps (Higham, ch. 3),
// with eps = 2^-24 for float and 2^-53 for double. Indexing, transpose or offset mistakes give
// errors of the size of the entries themselves, orders of magnitude above this bound.
#include <gtest/gtest.h>

#include <Eigen/Dense>
#include <cmath>
#include <limits>

#include "core/runtime_options.hpp"
#include "blas/gemm.hpp"
#include "trainers/config.hpp"
#include "core/error.hpp"
#include "test_support.hpp"

namespace magicvo {
namespace {

using RowMatrix = Eigen::Matrix<double, Eigen::Dynamic, Eigen::Dynamic, Eigen::RowMajor>;

struct GemmCase {
  size_t m, n, k;
  bool transpose_a, transpose_b;
};

// A stored matrix of `rows`×`cols` inside a flat buffer: starts at `offset`, rows `ld` apart.
template <typename T>
RowMatrix stored(const std::vector<T>& flat, size_t offset, size_t rows, size_t cols, size_t ld) {
  RowMatrix out(rows, cols);
  for (size_t r = 0; r < rows; ++r)
    for (size_t c = 0; c < cols; ++c) out(r, c) = flat[offset + r * ld + c];
  return out;
}

// The bound of the file's head for one element of C in precision T: its magnitude
// |alpha| sum |a b| + |beta| |c| times (k + 2) unit roundoffs, plus the smallest normal number.
template <typename T>
double dot_product_bound(size_t k, double magnitude) {
  return (k + 2) * (std::numeric_limits<T>::epsilon() / 2) * magnitude + std::numeric_limits<T>::min();
}

struct Check {
  double max_abs_error = 0, max_error_over_bound = 0;
};

// Runs one (batched) GEMM on the device and compares every element of C with the reference.
template <typename T>
Check run_case(const GemmCase& g, size_t pad, size_t offset, T alpha, T beta, size_t batch, uint32_t seed,
               Context& context = testing::device()) {
  const size_t a_rows = g.transpose_a ? g.k : g.m, a_cols = g.transpose_a ? g.m : g.k;
  const size_t b_rows = g.transpose_b ? g.n : g.k, b_cols = g.transpose_b ? g.k : g.n;
  const size_t lda = a_cols + pad, ldb = b_cols + pad, ldc = g.n + pad;
  const size_t stride_a = a_rows * lda + 3, stride_b = b_rows * ldb + 5, stride_c = g.m * ldc + 1;
  const auto a_host = testing::random_values<T>(offset + batch * stride_a, seed);
  const auto b_host = testing::random_values<T>(offset + batch * stride_b, seed + 1);
  const auto c_host = testing::random_values<T>(offset + batch * stride_c, seed + 2);
  auto a = Tensor<T>::from_host(context, {a_host.size()}, a_host);
  auto b = Tensor<T>::from_host(context, {b_host.size()}, b_host);
  auto c = Tensor<T>::from_host(context, {c_host.size()}, c_host);
  const auto ta = g.transpose_a ? Transpose::kYes : Transpose::kNo;
  const auto tb = g.transpose_b ? Transpose::kYes : Transpose::kNo;
  auto a_view = a.view(offset, {a.numel() - offset});
  auto b_view = b.view(offset, {b.numel() - offset});
  auto c_view = c.view(offset, {c.numel() - offset});
  if (batch == 1)
    gemm<T>(ta, tb, g.m, g.n, g.k, alpha, a_view, lda, b_view, ldb, beta, c_view, ldc);
  else
    gemm_strided_batched<T>(ta, tb, g.m, g.n, g.k, alpha, a_view, lda, stride_a, b_view, ldb, stride_b, beta, c_view,
                            ldc, stride_c, batch);
  const auto result = c.download();

  Check check;
  for (size_t i = 0; i < batch; ++i) {
    RowMatrix op_a = stored(a_host, offset + i * stride_a, a_rows, a_cols, lda);
    RowMatrix op_b = stored(b_host, offset + i * stride_b, b_rows, b_cols, ldb);
    if (g.transpose_a) op_a.transposeInPlace();
    if (g.transpose_b) op_b.transposeInPlace();
    const RowMatrix c0 = stored(c_host, offset + i * stride_c, g.m, g.n, ldc);
    const RowMatrix expected = double(alpha) * op_a * op_b + double(beta) * c0;
    const RowMatrix magnitude = std::abs(double(alpha)) * (op_a.cwiseAbs() * op_b.cwiseAbs()) +
                                std::abs(double(beta)) * c0.cwiseAbs();
    const RowMatrix got = stored(result, offset + i * stride_c, g.m, g.n, ldc);
    for (Eigen::Index r = 0; r < expected.rows(); ++r)
      for (Eigen::Index col = 0; col < expected.cols(); ++col) {
        const double error = std::abs(got(r, col) - expected(r, col));
        const double bound = dot_product_bound<T>(g.k, magnitude(r, col));
        check.max_abs_error = std::max(check.max_abs_error, error);
        check.max_error_over_bound = std::max(check.max_error_over_bound, error / bound);
      }
  }
  // Padding between rows and between batches must be left untouched.
  for (size_t i = 0; i < offset; ++i) EXPECT_EQ(result[i], c_host[i]) << "element before C's offset changed";
  for (size_t i = 0; i < batch; ++i)
    for (size_t r = 0; r < g.m; ++r)
      for (size_t col = g.n; col < ldc; ++col) {
        const size_t index = offset + i * stride_c + r * ldc + col;
        EXPECT_EQ(result[index], c_host[index]) << "padding of C changed at row " << r;
      }
  return check;
}

const std::vector<GemmCase> kCases = {
    {1, 1, 1, false, false},      {7, 7, 7, false, false},      {33, 33, 33, false, false},
    {1, 1000, 7, false, false},   {1000, 1, 33, false, false},  {7, 33, 1000, false, false},
    {33, 1000, 1, false, false},  {1000, 7, 1, false, false},   {64, 64, 64, false, false},
    {128, 96, 80, false, false},  {17, 5, 129, false, false},   {1000, 33, 1000, false, false},
    {33, 7, 1000, true, false},   {7, 1000, 33, false, true},   {1000, 7, 33, true, true},
    {2, 3, 4, true, false},       {65, 31, 17, false, true},    {257, 129, 65, true, true},
    {1, 1, 1000, true, true},     {100, 1, 1, false, false},    {400, 2, 100, false, true},
    {16, 400, 256, false, true},  {1000, 1000, 7, true, false}, {3, 1, 1000, true, true},
};

class GemmShapes : public ::testing::TestWithParam<size_t> {};

TEST_P(GemmShapes, FloatMatchesEigenWithinTheDotProductBound) {
  const size_t index = GetParam();
  const GemmCase& g = kCases[index];
  const float alphas[] = {1.0f, -0.75f, 2.0f};
  const float betas[] = {0.0f, 1.0f, -0.5f};
  const Check check = run_case<float>(g, /*pad=*/index % 3 * 2, /*offset=*/index % 4 * 5, alphas[index % 3],
                                      betas[(index / 3) % 3], 1, 100 + index);
  EXPECT_LE(check.max_error_over_bound, 1.0) << "max |error| " << check.max_abs_error;
  RecordProperty("max_abs_error", std::to_string(check.max_abs_error));
}

INSTANTIATE_TEST_SUITE_P(Shapes, GemmShapes, ::testing::Range<size_t>(0, kCases.size()),
                         [](const ::testing::TestParamInfo<size_t>& info) {
                           const GemmCase& g = kCases[info.param];
                           return std::to_string(g.m) + "x" + std::to_string(g.n) + "x" + std::to_string(g.k) +
                                  (g.transpose_a ? "_At" : "") + (g.transpose_b ? "_Bt" : "");
                         });

TEST(Gemm, BothTuningsMatchTheReferenceAndRepeatBitwise) {
  Context& context = testing::device();
  const GemmTuning in_force = gemm_tuning(context);
  for (GemmTuning tuning : {GemmTuning::kDatabase, GemmTuning::kPinned}) {
    set_gemm_tuning(context, tuning);
    for (const GemmCase& g : {GemmCase{129, 65, 257, false, false}, GemmCase{31, 300, 45, true, true}}) {
      const Check check = run_case<float>(g, 1, 2, 1.0f, 0.5f, 1, 21);
      EXPECT_LE(check.max_error_over_bound, 1.0) << gemm_tuning_name(tuning);
    }
    // Determinism: the same product twice gives the same bits.
    const auto values = testing::random_values<float>(300 * 200, 5);
    auto a = Tensor<float>::from_host(context, {300, 200}, values);
    Tensor<float> first(context, {300, 300}), second(context, {300, 300});
    gemm(Transpose::kNo, Transpose::kYes, 300, 300, 200, 1.0f, a, 200, a, 200, 0.0f, first, 300);
    gemm(Transpose::kNo, Transpose::kYes, 300, 300, 200, 1.0f, a, 200, a, 200, 0.0f, second, 300);
    EXPECT_EQ(first.download(), second.download()) << gemm_tuning_name(tuning);
  }
  set_gemm_tuning(context, in_force);
}

TEST(Gemm, StridedBatchedMatchesPerMatrixReference) {
  for (const GemmCase& g : {GemmCase{33, 7, 65, false, false}, GemmCase{7, 129, 33, true, false},
                            GemmCase{64, 17, 9, false, true}, GemmCase{1, 1, 300, true, true}}) {
    const Check check = run_case<float>(g, 1, 3, 0.5f, 1.0f, 4, 7);
    EXPECT_LE(check.max_error_over_bound, 1.0) << g.m << "x" << g.n << "x" << g.k;
  }
}

TEST(Gemm, DoublePrecisionWhereTheDeviceHasFp64) {
  MAGICVO_REQUIRE(testing::device().has_fp64(), "no cl_khr_fp64 on " << testing::device().info().name);
  for (const GemmCase& g : {GemmCase{33, 1000, 7, false, true}, GemmCase{129, 65, 257, true, false},
                            GemmCase{1, 1, 1, true, true}}) {
    const Check check = run_case<double>(g, 2, 1, -1.5, 0.25, 1, 11);
    EXPECT_LE(check.max_error_over_bound, 1.0) << g.m << "x" << g.n << "x" << g.k;
    const Check batched = run_case<double>(g, 0, 0, 1.0, 0.0, 3, 12);
    EXPECT_LE(batched.max_error_over_bound, 1.0) << g.m << "x" << g.n << "x" << g.k << " batched";
  }
}

TEST(Gemm, BadArgumentsNameTheRoutineAndOperand) {
  Context& context = testing::device();
  Tensor<float> a(context, {4, 4}), b(context, {4, 4}), c(context, {4, 4});
  const std::string small_ld =
      testing::error_of([&] { gemm(Transpose::kNo, Transpose::kNo, 4, 4, 4, 1.0f, a, 3, b, 4, 0.0f, c, 4); });
  EXPECT_NE(small_ld.find("CLBlast Sgemm"), std::string::npos) << small_ld;
  EXPECT_NE(small_ld.find("leading dimension of A"), std::string::npos) << small_ld;
  const std::string too_small =
      testing::error_of([&] { gemm(Transpose::kNo, Transpose::kNo, 5, 4, 4, 1.0f, a, 4, b, 4, 0.0f, c, 4); });
  EXPECT_NE(too_small.find("matrix A"), std::string::npos) << too_small;
  EXPECT_NE(too_small.find("needs 20 elements"), std::string::npos) << too_small;
}

}  // namespace
}  // namespace magicvo

namespace magicvo {
namespace {

// BLAS's contract for beta = 0: C is written, never read, so a fresh buffer may hold anything (NaNs
// included: 0 * NaN is NaN). Every shape of kCases and the LSTM's recurrent update (rows far apart,
// ending at the buffer's end), on each backend the device offers, over C filled with NaN: every
// element must equal the product (within the dot-product bound of the file's head), and the padding
// between rows must still hold its NaNs.
TEST(Gemm, BetaZeroNeverReadsC) {
  RuntimeOptions options = runtime_options();
  options.gemm_backend = "";
  const ScopedRuntimeOptions backend_under_test(options);
  std::vector<GemmBackend> backends = {GemmBackend::kClblast};
  if (testing::device().info().is_cpu) backends.push_back(GemmBackend::kHost);
  std::vector<GemmCase> cases = kCases;
  cases.push_back({2, 12, 3, false, true});
  cases.push_back({8, 12, 6, false, true});
  for (GemmBackend backend : backends) {
    Context context(testing::device().info());
    set_gemm_backend(context, backend);
    for (const GemmCase& g : cases) {
      const size_t a_rows = g.transpose_a ? g.k : g.m, a_cols = g.transpose_a ? g.m : g.k;
      const size_t b_rows = g.transpose_b ? g.n : g.k, b_cols = g.transpose_b ? g.k : g.n;
      const size_t ldc = g.n + 5;
      const auto a_host = testing::random_values<float>(a_rows * a_cols, 21);
      const auto b_host = testing::random_values<float>(b_rows * b_cols, 22);
      auto a = Tensor<float>::from_host(context, {a_host.size()}, a_host);
      auto b = Tensor<float>::from_host(context, {b_host.size()}, b_host);
      Tensor<float> c(context, {(g.m - 1) * ldc + g.n});
      c.fill(std::numeric_limits<float>::quiet_NaN());
      gemm<float>(g.transpose_a ? Transpose::kYes : Transpose::kNo, g.transpose_b ? Transpose::kYes : Transpose::kNo,
                  g.m, g.n, g.k, 1.0f, a, a_cols, b, b_cols, 0.0f, c, ldc);
      const auto got = c.download();
      RowMatrix op_a = stored(a_host, 0, a_rows, a_cols, a_cols), op_b = stored(b_host, 0, b_rows, b_cols, b_cols);
      if (g.transpose_a) op_a.transposeInPlace();
      if (g.transpose_b) op_b.transposeInPlace();
      const RowMatrix expected = op_a * op_b, magnitude = op_a.cwiseAbs() * op_b.cwiseAbs();
      size_t wrong = 0, padding_written = 0;
      for (size_t r = 0; r < g.m; ++r) {
        for (size_t col = 0; col < g.n; ++col) {
          if (!(std::abs(got[r * ldc + col] - expected(r, col)) <= dot_product_bound<float>(g.k, magnitude(r, col))))
            ++wrong;
        }
        for (size_t col = g.n; col < ldc && r + 1 < g.m; ++col)
          if (!std::isnan(got[r * ldc + col])) ++padding_written;
      }
      EXPECT_EQ(wrong, 0u) << g.m << "x" << g.n << "x" << g.k << " ta " << g.transpose_a << " tb " << g.transpose_b
                           << " on " << (backend == GemmBackend::kHost ? "host" : "clblast");
      EXPECT_EQ(padding_written, 0u) << g.m << "x" << g.n << "x" << g.k;
    }
  }
}

// gemm.backend: auto means the host's BLAS on a CPU device and CLBlast elsewhere; a context keeps
// what it was set to; the runtime option ($MAGICVO_GEMM_BACKEND) overrides both; a wrong name is refused.
TEST(GemmBackend, AutoSettingAndEnvironment) {
  Context& context = testing::device();
  RuntimeOptions options = runtime_options();
  options.gemm_backend = "";
  {
    ScopedRuntimeOptions none(options);
    set_gemm_backend(context, GemmBackend::kAuto);
    EXPECT_EQ(gemm_backend(context), context.info().is_cpu ? GemmBackend::kHost : GemmBackend::kClblast);
    set_gemm_backend(context, GemmBackend::kClblast);
    EXPECT_EQ(gemm_backend(context), GemmBackend::kClblast);
  }
  options.gemm_backend = "auto";
  {
    ScopedRuntimeOptions forced(options);
    EXPECT_EQ(gemm_backend(context), context.info().is_cpu ? GemmBackend::kHost : GemmBackend::kClblast);
  }
  options.gemm_backend = "cublas";
  {
    ScopedRuntimeOptions wrong(options);
    EXPECT_NE(testing::error_of([&] { gemm_backend(context); }).find("MAGICVO_GEMM_BACKEND"), std::string::npos);
  }
  set_gemm_backend(context, GemmBackend::kAuto);
  EXPECT_EQ(parse_config("gemm:\n  backend: clblast\n", "g.yaml").gemm_backend, GemmBackend::kClblast);
  EXPECT_EQ(parse_config("model:\n  seed: 2\n", "g.yaml").gemm_backend, GemmBackend::kAuto);
  EXPECT_NE(testing::error_of([] { parse_config("gemm:\n  backend: cublas\n", "g.yaml"); })
                .find("gemm.backend = 'cublas' is not one of: auto, clblast or host"),
            std::string::npos);
}

// Few rows against a large B (2^20 elements or more) read B once: on the host backend
// blas/host_skinny.hpp (B transposed or not), on CLBlast's devices kernels/skinny.cl (B transposed)
// in both of its walks (a CPU device's contiguous runs and a GPU's interleaved vectors). Through
// gemm(), against the Eigen reference within the dot-product bound, with tails in k (not a multiple
// of 16), padding and offsets, beta 0 over NaNs in C, and the same bits twice.
// $MAGICVO_GEMM_BACKEND (which CI sets for a whole pass) would override the backend under test, so
// the option is cleared for the test's length.
TEST(Gemm, SkinnyProductsMatchTheReferenceOnEveryPath) {
  RuntimeOptions options = runtime_options();
  options.gemm_backend = "";
  const ScopedRuntimeOptions backend_under_test(options);
  const GemmCase cases[] = {{6, 4000, 300, false, true},  {16, 2000, 525, false, true}, {5, 1030, 1031, false, true},
                            {1, 1024, 1024, false, true}, {6, 3001, 350, false, false}, {1, 1030, 1031, false, false},
                            {16, 1100, 1000, false, false}};
  struct Path {
    const char* name;
    bool is_cpu;
    GemmBackend backend;
  };
  for (const Path& path : {Path{"host", true, GemmBackend::kHost}, Path{"skinny.cl, CPU walk", true, GemmBackend::kClblast},
                           Path{"skinny.cl, GPU walk", false, GemmBackend::kClblast}}) {
    DeviceEntry entry = testing::device().info();
    entry.is_cpu = path.is_cpu;
    Context context(entry);
    set_gemm_backend(context, path.backend);
    for (const GemmCase& g : cases) {
      for (const auto& [alpha, beta] : {std::pair{1.0f, 0.0f}, std::pair{-0.75f, 1.0f}, std::pair{2.0f, -0.5f}}) {
        const Check check = run_case<float>(g, 3, 7, alpha, beta, 1, 11, context);
        EXPECT_LE(check.max_error_over_bound, 1.0)
            << g.m << "x" << g.n << "x" << g.k << " tb " << g.transpose_b << " beta " << beta << " on " << path.name;
      }
      // beta = 0: C is written, never read (it may hold NaNs); twice gives the same bits.
      const size_t b_elements = g.n * g.k;
      auto a = Tensor<float>::from_host(context, {g.m * g.k}, testing::random_values<float>(g.m * g.k, 3));
      auto b = Tensor<float>::from_host(context, {b_elements}, testing::random_values<float>(b_elements, 4));
      Tensor<float> c(context, {g.m * g.n});
      c.fill(std::numeric_limits<float>::quiet_NaN());
      const auto tb = g.transpose_b ? Transpose::kYes : Transpose::kNo;
      gemm<float>(Transpose::kNo, tb, g.m, g.n, g.k, 1.0f, a, g.k, b, g.transpose_b ? g.k : g.n, 0.0f, c, g.n);
      const auto first = c.download();
      for (float v : first) ASSERT_TRUE(std::isfinite(v)) << g.m << "x" << g.n << "x" << g.k << " on " << path.name;
      gemm<float>(Transpose::kNo, tb, g.m, g.n, g.k, 1.0f, a, g.k, b, g.transpose_b ? g.k : g.n, 0.0f, c, g.n);
      EXPECT_EQ(c.download(), first) << g.m << "x" << g.n << "x" << g.k << " on " << path.name;
    }
  }
}

}  // namespace
}  // namespace magicvo
