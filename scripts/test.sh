#!/usr/bin/env bash
# The README's test command: set-up (packages and build), then every test with ctest. On a CPU
# device GEMMs run on the host's BLAS by default (gemm backend auto), so the suite runs a second
# time with CLBlast, the GEMM of every other device: both backends stay green.
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup.sh
BUILD_DIR=${MAGICVO_BUILD_DIR:-build}
ctest --test-dir "$BUILD_DIR" --output-on-failure -j"$(nproc)" "$@"
selected=$("$BUILD_DIR"/magicvo devices | grep '^selected:' | awk '{print $2}')
if "$BUILD_DIR"/magicvo devices | grep -q "^$selected  *CPU "; then
  # The data-parallel tests exchange host copies of the gradients, whichever backend made them: once is enough.
  echo "test.sh: again with MAGICVO_GEMM_BACKEND=clblast (without Distributed.*)"
  MAGICVO_GEMM_BACKEND=clblast ctest --test-dir "$BUILD_DIR" --output-on-failure -j"$(nproc)" -E '^Distributed\.' "$@"
fi
