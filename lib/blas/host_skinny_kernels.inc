// The kernels of blas/host_skinny.cpp, included there once per instruction set inside
// `#pragma GCC target(...)` and a namespace of their own, so that each copy is compiled for its
// instructions. No #include here: the file is read inside a namespace. The includer defines
// kVectorBytes, the instruction set's register width, and kRegisterVectors, how many registers it
// has, from which each kernel sizes its block of sums.
//
// Every row count is its own function (noinline): one function holding all sixteen, fully
// unrolled, took GCC 4 minutes to compile.

// One register: 64 bytes on AVX-512, 32 on AVX2. Wider generic vectors than the registers are
// lowered badly: GCC kept 64-byte vectors on AVX2 on the stack, and read B at 5 GB/s of 26.
template <typename T>
struct Vector {
  typedef T type __attribute__((vector_size(kVectorBytes)));
  static constexpr size_t lanes = kVectorBytes / sizeof(T);
};
template <typename T>
using Vec = typename Vector<T>::type;

template <typename T>
[[gnu::always_inline]] inline Vec<T> load(const T* p) {
  Vec<T> v;
  __builtin_memcpy(&v, p, sizeof v);
  return v;
}
template <typename T>
[[gnu::always_inline]] inline void store(T* p, const Vec<T>& v) {
  __builtin_memcpy(p, &v, sizeof v);
}

// Whether a block of `rows` x `width` vectors (the sums, plus one row of operands) and `extra` more
// fits the registers; one that does not spills to the stack on every step. Before both this and the
// register-wide vectors, AVX2 ran the paper's Bi-LSTM at 6x its bandwidth limit (now 1.4x).
constexpr bool registers_fit(int rows, int width, int extra) { return rows * width + extra <= kRegisterVectors; }

// The lanes' sum as a fixed tree: lane l + half is added to lane l, halving until one is left.
template <typename T>
[[gnu::always_inline]] inline T lane_sum(Vec<T> v) {
  T s[Vector<T>::lanes];
  __builtin_memcpy(s, &v, sizeof s);
#pragma GCC unroll 4
  for (size_t half = Vector<T>::lanes / 2; half > 0; half /= 2)
#pragma GCC unroll 8
    for (size_t l = 0; l < half; ++l) s[l] += s[l + half];
  return s[0];
}

template <typename T>
[[gnu::always_inline]] inline T scaled(T sum, T alpha, T beta, const T& c) {
  return beta == T(0) ? alpha * sum : alpha * sum + beta * c;
}

// The short scalar tails are functions of their own, not unrolled into every row count: they cost
// nothing at run time and most of the compile time when inlined. The order of the sum is the same.

// sum + a[0] * b[0] + ... + a[n-1] * b[n-1], in that order: a dot product's k % lanes tail.
template <typename T>
[[gnu::noinline]] T dot_tail(T sum, const T* a, const T* b, size_t n) {
  for (size_t p = 0; p < n; ++p) sum += a[p] * b[p];
  return sum;
}

// C[i, j] for columns j0..j1: M dot products per row of B, each the lane tree of register-wide partial sums
// over k's whole vectors, then the k % lanes tail in order. R rows of B at a time share each load
// of A (M x R sums in registers); the order of every sum is the same for any R.
template <typename T, int M, int R>
[[gnu::always_inline]] inline void nt_rows(size_t j, size_t k, T alpha, const T* a, size_t lda, const T* b,
                                           size_t ldb, T beta, T* c, size_t ldc) {
  constexpr size_t L = Vector<T>::lanes;
  const size_t whole = k / L * L;
  Vec<T> acc[R][M] = {};
  for (size_t p = 0; p < whole; p += L) {
    Vec<T> bv[R];
#pragma GCC unroll 4
    for (int r = 0; r < R; ++r) bv[r] = load(b + (j + r) * ldb + p);
#pragma GCC unroll 16
    for (int i = 0; i < M; ++i) {
      const Vec<T> av = load(a + i * lda + p);
#pragma GCC unroll 4
      for (int r = 0; r < R; ++r) acc[r][i] += av * bv[r];
    }
  }
#pragma GCC unroll 4
  for (int r = 0; r < R; ++r) {
    const T* bj = b + (j + r) * ldb;
#pragma GCC unroll 16
    for (int i = 0; i < M; ++i) {
      const T sum = dot_tail<T>(lane_sum<T>(acc[r][i]), a + i * lda + whole, bj + whole, k - whole);
      c[i * ldc + j + r] = scaled(sum, alpha, beta, c[i * ldc + j + r]);
    }
  }
}

template <typename T, int M>
[[gnu::noinline]] void nt_columns(size_t j0, size_t j1, size_t k, T alpha, const T* a, size_t lda,
                                              const T* b, size_t ldb, T beta, T* c, size_t ldc) {
  constexpr int R = registers_fit(M + 1, 4, 1) ? 4 : registers_fit(M + 1, 2, 1) ? 2 : 1;  // R rows of B
  size_t j = j0;
  for (; j + R <= j1; j += R) nt_rows<T, M, R>(j, k, alpha, a, lda, b, ldb, beta, c, ldc);
  for (; j < j1; ++j) nt_rows<T, M, 1>(j, k, alpha, a, lda, b, ldb, beta, c, ldc);
}

// Rows of B per pass over a thread's columns: the pass streams this many rows side by side, each a
// long sequential run, while the partial sums wait in the thread's scratch between passes. Measured
// on the input gradient at the paper's size (6 x 30,720 x 4,000, 2 threads): 1 row 111 ms (the
// scratch's traffic), 2 rows 66, 4 rows 51-56, 8 rows 53, 16 rows 62, 32 rows 77. Cutting the
// columns into chunks whose scratch stays in L1 (512 to 2,048 columns) was slower (61-91 ms):
// the rows' runs get short.
constexpr size_t kRowsPerPass = 4;

// G vectors of columns starting at `col` (relative to the thread's first column c0), rows j0..j1 of
// B: M x G partial sums in registers, from and back to the scratch `s` (M rows of `width`), or
// scaled into C after the last rows. Every element's sum adds the rows in order, whatever the blocking.
template <typename T, int M, int G>
[[gnu::always_inline]] inline void nn_block(size_t col, size_t j0, size_t j1, bool first, bool last, size_t width,
                                            T alpha, const T* a, size_t lda, const T* b, size_t ldb, T beta, T* c,
                                            size_t ldc, T* s) {
  constexpr size_t L = Vector<T>::lanes;
  Vec<T> acc[M][G];
#pragma GCC unroll 16
  for (int i = 0; i < M; ++i)
#pragma GCC unroll 4
    for (int g = 0; g < G; ++g) acc[i][g] = first ? Vec<T>{} : load(s + i * width + col + g * L);
  for (size_t j = j0; j < j1; ++j) {
    Vec<T> bv[G];
#pragma GCC unroll 4
    for (int g = 0; g < G; ++g) bv[g] = load(b + j * ldb + col + g * L);
#pragma GCC unroll 16
    for (int i = 0; i < M; ++i) {
      const T aij = a[i * lda + j];
#pragma GCC unroll 4
      for (int g = 0; g < G; ++g) acc[i][g] += aij * bv[g];
    }
  }
#pragma GCC unroll 16
  for (int i = 0; i < M; ++i)
#pragma GCC unroll 4
    for (int g = 0; g < G; ++g) {
      if (!last) {
        store(s + i * width + col + g * L, acc[i][g]);
        continue;
      }
      T* ci = c + i * ldc + col + g * L;
      const Vec<T> value = beta == T(0) ? alpha * acc[i][g] : alpha * acc[i][g] + beta * load(ci);
      store(ci, value);
    }
}

// One of the last columns (fewer than a vector) for rows j0..j1 of B, as nn_block does for a vector.
template <typename T>
[[gnu::noinline]] void nn_column(int m, size_t col, size_t j0, size_t j1, bool first, bool last, size_t width, T alpha,
                                 const T* a, size_t lda, const T* b, size_t ldb, T beta, T* c, size_t ldc, T* s) {
  for (int i = 0; i < m; ++i) {
    T sum = first ? T(0) : s[i * width + col];
    for (size_t j = j0; j < j1; ++j) sum += a[i * lda + j] * b[j * ldb + col];
    if (last)
      c[i * ldc + col] = scaled(sum, alpha, beta, c[i * ldc + col]);
    else
      s[i * width + col] = sum;
  }
}

// C's columns c0..c1 (c0 a multiple of the lanes): passes of kRowsPerPass rows of B over groups
// of G vectors of columns, the last columns (fewer than a vector) one by one.
template <typename T, int M>
[[gnu::noinline]] void nn_columns(size_t c0, size_t c1, size_t k, T alpha, const T* a, size_t lda,
                                              const T* b, size_t ldb, T beta, T* c, size_t ldc, T* s) {
  constexpr size_t L = Vector<T>::lanes;
  constexpr int G = registers_fit(M + 1, 4, 1) ? 4 : registers_fit(M + 1, 2, 1) ? 2 : 1;  // G vectors of C
  const size_t width = c1 - c0, whole = width / L * L;
  b += c0;
  c += c0;
  for (size_t j0 = 0; j0 < k; j0 += kRowsPerPass) {
    const size_t j1 = std::min(k, j0 + kRowsPerPass);
    const bool first = j0 == 0, last = j1 == k;
    size_t col = 0;
    for (; col + G * L <= whole; col += G * L)
      nn_block<T, M, G>(col, j0, j1, first, last, width, alpha, a, lda, b, ldb, beta, c, ldc, s);
    for (; col < whole; col += L) nn_block<T, M, 1>(col, j0, j1, first, last, width, alpha, a, lda, b, ldb, beta, c, ldc, s);
    for (; col < width; ++col)
      nn_column<T>(M, col, j0, j1, first, last, width, alpha, a, lda, b, ldb, beta, c, ldc, s);
  }
}

// The row count as a template argument, so that the sums stay in registers.
#define MAGICVO_FOR_ROWS(m, call)                                                            \
  switch (m) {                                                                               \
    case 1: call(1); break;   case 2: call(2); break;   case 3: call(3); break;   case 4: call(4); break;   \
    case 5: call(5); break;   case 6: call(6); break;   case 7: call(7); break;   case 8: call(8); break;   \
    case 9: call(9); break;   case 10: call(10); break; case 11: call(11); break; case 12: call(12); break; \
    case 13: call(13); break; case 14: call(14); break; case 15: call(15); break; case 16: call(16); break; \
    default: fail("host skinny product: {} rows, at most {}", m, kHostSkinnyRows);          \
  }

// The entry points: the row count becomes a template argument, so that the sums stay in registers.
void nt(size_t m, size_t j0, size_t j1, size_t k, float alpha, const float* a, size_t lda, const float* b, size_t ldb,
        float beta, float* c, size_t ldc) {
#define MAGICVO_NT(M) nt_columns<float, M>(j0, j1, k, alpha, a, lda, b, ldb, beta, c, ldc)
  MAGICVO_FOR_ROWS(m, MAGICVO_NT)
#undef MAGICVO_NT
}

void nn(size_t m, size_t c0, size_t c1, size_t k, float alpha, const float* a, size_t lda, const float* b, size_t ldb,
        float beta, float* c, size_t ldc, float* s) {
#define MAGICVO_NN(M) nn_columns<float, M>(c0, c1, k, alpha, a, lda, b, ldb, beta, c, ldc, s)
  MAGICVO_FOR_ROWS(m, MAGICVO_NN)
#undef MAGICVO_NN
}

#undef MAGICVO_FOR_ROWS
