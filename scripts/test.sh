#!/usr/bin/env bash
# The README's test command: set-up (packages and build), then every test with ctest. On a CPU
# device GEMMs run on the host's BLAS by default (gemm backend auto), so the suite runs a second
# time as a GPU would run it: GEMMs through CLBlast, the GEMM of every other device, and PoCL
# limited to work-groups of 64 items (as some GPUs offer). Both backends stay green.
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup.sh
BUILD_DIR=${MAGICVO_BUILD_DIR:-build}
# Tests that run in the first pass only (and under ASan, scripts/asan.sh), not again per backend.
export MAGICVO_ONCE_ONLY='^(Distributed|Install|Export|Footage|Teardown|Outputs|Inputs|RunFolder|Checkpoint|CommandLine|Config|DeviceSelection|Synth)\.|^Resume\.RandomKills'
ctest --test-dir "$BUILD_DIR" --output-on-failure -j"$(nproc)" "$@"
selected=$("$BUILD_DIR"/magicvo devices | grep '^selected:' | awk '{print $2}')
if "$BUILD_DIR"/magicvo devices | grep -q "^$selected  *CPU "; then
  # The tests of what surrounds the model (MPI ranks, the install, export, video, the kills of
  # a run, the checked outputs and inputs, the run folder's owner, checkpoint files, the command
  # line, configs, device selection, rendering) compare runs of one backend with each other or
  # test what no GEMM touches: once is enough. Bitwise
  # resume under this backend is Trainer.ResumingGivesBitwiseTheSameRun's. The exit with a cold
  # kernel cache (Teardown) would only compile CLBlast's kernels cold again (187 s of 313).
  echo "test.sh: again as a GPU: MAGICVO_GEMM_BACKEND=clblast POCL_MAX_WORK_GROUP_SIZE=64 (without $MAGICVO_ONCE_ONLY)"
  MAGICVO_GEMM_BACKEND=clblast POCL_MAX_WORK_GROUP_SIZE=64 ctest --test-dir "$BUILD_DIR" --output-on-failure -j"$(nproc)" -E "$MAGICVO_ONCE_ONLY" "$@"
fi
