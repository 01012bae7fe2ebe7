#!/usr/bin/env bash
# The suite on other CPUs' code paths, on this machine. Three libraries pick their code by the CPU
# they find: OpenBLAS (its kernels per core type), PoCL (the kernels it compiles, for the host's
# CPU) and the host skinny products (AVX-512 or AVX2). A bound that holds on one path only fails on
# the next CI machine, so each lane forces all three to a smaller CPU's choice:
#   avx2     OpenBLAS's Haswell kernels, PoCL compiling for Haswell, skinny products in AVX2: what
#            an AVX2 machine (AMD EPYC, Intel before Skylake-SP) runs. Run only where the CPU has
#            more (AVX-512); on an AVX2 CPU it is the native path, which scripts/test.sh runs.
#   no-avx2  OpenBLAS's Sandybridge kernels (AVX without FMA), PoCL compiling for plain x86-64
#            (SSE2), skinny products off (OpenBLAS computes them): a CPU without AVX2 or FMA.
# Usage: scripts/cpu-paths.sh [ctest arguments]; MAGICVO_CPU_PATHS="avx2 no-avx2" picks lanes.
# By default a lane runs the tests whose figures come from these libraries, labelled cpu_paths
# (tests/test_properties.cmake): the kernels, layers, GEMMs, gradient checks, optimizers, the
# model's steps, PyTorch parity, the device limits and the two tests of N ranks against one process. MAGICVO_CPU_PATHS_ALL=1 runs the whole suite (what
# surrounds the model, data, metrics, the CLI, the kills of a run: host code in double, or runs
# of one path compared with each other).
set -euo pipefail
cd "$(dirname "$0")/.."
BUILD_DIR=${MAGICVO_BUILD_DIR:-build}
lanes=${MAGICVO_CPU_PATHS:-"avx2 no-avx2"}
select=(-L cpu_paths)
[ "${MAGICVO_CPU_PATHS_ALL:-0}" = 1 ] && select=()
cache_root=$(mktemp -d "${TMPDIR:-/tmp}/magicvo-cpu-paths.XXXXXX")
trap 'rm -rf "$cache_root"' EXIT
for lane in $lanes; do
  lane_exclude='^$'
  case $lane in
    avx2)
      if ! grep -qw avx512f /proc/cpuinfo; then
        echo "cpu-paths: avx2: this CPU's own path (it has no AVX-512): scripts/test.sh runs it"
        continue
      fi
      paths=(OPENBLAS_CORETYPE=Haswell MAGICVO_HOST_ISA=avx2 POCL_LLVM_CPU_NAME=haswell POCL_KERNELLIB_NAME=avx2) ;;
    no-avx2)
      paths=(OPENBLAS_CORETYPE=Sandybridge MAGICVO_HOST_ISA=none POCL_LLVM_CPU_NAME=x86-64 POCL_KERNELLIB_NAME=sse2)
      # HostSkinny.* test the AVX kernels themselves, which this lane turns off (Gemm.* test the
      # products it runs instead).
      lane_exclude='^HostSkinny\.' ;;
    *) echo "cpu-paths: unknown lane '$lane' (known: avx2, no-avx2)" >&2; exit 2 ;;
  esac
  # PoCL's kernel cache is kept per lane: a binary compiled for one CPU must not serve another.
  env "${paths[@]}" POCL_CACHE_DIR="$cache_root/$lane" "$BUILD_DIR"/magicvo devices | grep '^host GEMM' \
    | sed "s/^/cpu-paths: $lane: ${paths[*]}: /"
  env "${paths[@]}" POCL_CACHE_DIR="$cache_root/$lane" \
    ctest --test-dir "$BUILD_DIR" --output-on-failure -j"$(nproc)" "${select[@]}" -E "$lane_exclude" "$@"
done
