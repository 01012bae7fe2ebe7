#!/usr/bin/env bash
# The README's test command: set-up (packages and build), then every test with ctest. On a CPU
# device GEMMs run on the host's BLAS by default (gemm backend auto), so the suite runs a second
# time as a GPU would run it: GEMMs through CLBlast, the GEMM of every other device, and PoCL
# limited to work-groups of 64 items (as some GPUs offer). Both backends stay green.
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup.sh
BUILD_DIR=${MAGICVO_BUILD_DIR:-build}
ctest --test-dir "$BUILD_DIR" --output-on-failure -j"$(nproc)" "$@"
selected=$("$BUILD_DIR"/magicvo devices | grep '^selected:' | awk '{print $2}')
if "$BUILD_DIR"/magicvo devices | grep -q "^$selected  *CPU "; then
  # The tests labelled `once` (tests/test_properties.cmake: what surrounds the model) compare
  # runs of one backend with each other or test what no GEMM touches: once is enough. Bitwise
  # resume under this backend is Trainer.ResumingGivesBitwiseTheSameRun's. The exit with a cold
  # kernel cache (Teardown) would only compile CLBlast's kernels cold again (187 s of 313).
  echo "test.sh: again as a GPU: MAGICVO_GEMM_BACKEND=clblast POCL_MAX_WORK_GROUP_SIZE=64 (without the tests labelled once)"
  MAGICVO_GEMM_BACKEND=clblast POCL_MAX_WORK_GROUP_SIZE=64 ctest --test-dir "$BUILD_DIR" --output-on-failure -j"$(nproc)" -LE once "$@"
fi
