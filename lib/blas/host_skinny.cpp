#include "blas/host_skinny.hpp"

#include <algorithm>
#include <cstdlib>
#include <vector>

#include "core/enum_names.hpp"
#include "core/runtime_options.hpp"
#include "core/error.hpp"

namespace magicvo {
namespace {

// The same code for two instruction sets; the CPU's best is chosen once (OpenBLAS does the same).
// A CPU with neither keeps OpenBLAS for these products (host_skinny_available).
// MAGICVO_HOST_ISA=avx2 or none caps the choice, so one machine runs the code paths of smaller
// CPUs (the tests' other-CPU lanes, scripts/cpu-paths.sh); a value above the CPU's is refused.
enum class Isa { kNone, kAvx2, kAvx512 };
inline constexpr EnumNames<Isa, 3> kIsaNames{{{Isa::kNone, "none"}, {Isa::kAvx2, "avx2"}, {Isa::kAvx512, "avx512"}}};
constexpr const auto& enum_names(Isa) { return kIsaNames; }

Isa host_isa() {
  static const Isa isa = [] {
    __builtin_cpu_init();
    Isa best = Isa::kNone;
    if (__builtin_cpu_supports("avx512f") && __builtin_cpu_supports("fma")) best = Isa::kAvx512;
    else if (__builtin_cpu_supports("avx2") && __builtin_cpu_supports("fma")) best = Isa::kAvx2;
    const std::string& forced = runtime_options().host_isa;
    if (forced.empty()) return best;
    const Isa asked = parse_enum<Isa>(forced, "MAGICVO_HOST_ISA");
    if (asked > best) fail("MAGICVO_HOST_ISA={}: this CPU's best is {}", forced, name_of(best));
    return asked;
  }();
  return isa;
}

// Each copy of the kernels is compiled under its target, in its own namespace. GCC applies the
// pragma to the templates defined inside it and so to their instantiations.
#pragma GCC push_options
#pragma GCC target("avx512f,fma")
namespace avx512 {
constexpr size_t kVectorBytes = 64;
constexpr int kRegisterVectors = 32;
#include "blas/host_skinny_kernels.inc"
}  // namespace avx512
#pragma GCC pop_options

#pragma GCC push_options
#pragma GCC target("avx2,fma")
namespace avx2 {
constexpr size_t kVectorBytes = 32;
constexpr int kRegisterVectors = 16;
#include "blas/host_skinny_kernels.inc"
}  // namespace avx2
#pragma GCC pop_options

// Thread `part` of `parts`: columns in whole 64-byte vectors of floats (whole registers on either
// instruction set), the last part to n.
std::pair<size_t, size_t> part_columns(size_t n, size_t part, size_t parts) {
  constexpr size_t L = 64 / sizeof(float);
  const size_t units = (n + L - 1) / L;
  return {std::min(n, units * part / parts * L), std::min(n, units * (part + 1) / parts * L)};
}

// The frame both products share: check the call, split C's columns over the threads (fixed by n
// and parts, so each element's sum is the same whatever runs it), and give each non-empty part
// to `run(c0, c1, isa)`.
template <typename Run>
void run_on_columns(const char* which, WorkerPool& pool, size_t parts, size_t m, size_t n, const Run& run) {
  if (m == 0 || m > kHostSkinnyRows) fail("host skinny product ({}): {} rows of C, 1 to {} supported", which, m, kHostSkinnyRows);
  const Isa isa = host_isa();
  if (isa == Isa::kNone) fail("host skinny product ({}): this CPU has neither AVX-512 nor AVX2 with FMA", which);
  parts = std::min(parts, pool.threads());
  pool.run(parts, [&](size_t part) {
    const auto [c0, c1] = part_columns(n, part, parts);
    if (c0 != c1) run(c0, c1, isa);
  });
}

}  // namespace

bool host_skinny_available() { return host_isa() != Isa::kNone; }
const char* host_skinny_isa() { return name_of(host_isa()); }

void host_skinny_nt(WorkerPool& pool, size_t parts, size_t m, size_t n, size_t k, float alpha, const float* a,
                    size_t lda, const float* b, size_t ldb, float beta, float* c, size_t ldc) {
  run_on_columns("nt", pool, parts, m, n, [&](size_t j0, size_t j1, Isa isa) {
    (isa == Isa::kAvx512 ? avx512::nt : avx2::nt)(m, j0, j1, k, alpha, a, lda, b, ldb, beta, c, ldc);
  });
}

void host_skinny_nn(WorkerPool& pool, size_t parts, size_t m, size_t n, size_t k, float alpha, const float* a,
                    size_t lda, const float* b, size_t ldb, float beta, float* c, size_t ldc) {
  run_on_columns("nn", pool, parts, m, n, [&](size_t c0, size_t c1, Isa isa) {
    // The partial sums between passes: M rows of this part's columns, kept per thread across calls.
    thread_local std::vector<float> scratch;
    if (scratch.size() < m * (c1 - c0)) scratch.resize(m * (c1 - c0));
    (isa == Isa::kAvx512 ? avx512::nn : avx2::nn)(m, c0, c1, k, alpha, a, lda, b, ldb, beta, c, ldc, scratch.data());
  });
}

}  // namespace magicvo
