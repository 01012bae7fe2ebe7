#!/usr/bin/env bash
# The test suite, the `magicvo` commands it runs among them, under AddressSanitizer: a separate
# build in build-asan/ (set-up first, as scripts/test.sh does). Any error ASan reports fails the
# test that hit it. With leak checking on (below), leaks inside the OpenCL driver stack (PoCL, its
# LLVM, the ICD loader) are suppressed by scripts/lsan.supp.
set -euo pipefail
cd "$(dirname "$0")/.."
MAGICVO_SKIP_BUILD=1 scripts/setup.sh
BUILD_DIR=${MAGICVO_ASAN_BUILD_DIR:-build-asan}
# -O1 without debug information: the whole tree in 2.6 min on two cores (RelWithDebInfo had built a
# fifth of it in 6 min), and ASan's reports still name every function.
cmake -S . -B "$BUILD_DIR" -DCMAKE_BUILD_TYPE=Release -DCMAKE_CXX_FLAGS_RELEASE="-O1 -DNDEBUG" \
  -DCMAKE_CXX_FLAGS="-fsanitize=address -fno-omit-frame-pointer" \
  -DCMAKE_EXE_LINKER_FLAGS="-fsanitize=address" -DCMAKE_SHARED_LINKER_FLAGS="-fsanitize=address"
cmake --build "$BUILD_DIR" -j"$(nproc)"
# Leak checking is off unless MAGICVO_ASAN_LEAKS=1: two full runs with it found no leak, and in a
# third LeakSanitizer's own tracer crashed at exit (signal 11 while stopping PoCL's threads), which
# would make CI fail at random. Memory errors are checked either way.
LEAKS=${MAGICVO_ASAN_LEAKS:-0}
export ASAN_OPTIONS="abort_on_error=0:halt_on_error=1:detect_leaks=$LEAKS:exitcode=23${ASAN_OPTIONS:+:$ASAN_OPTIONS}"
export LSAN_OPTIONS="suppressions=$PWD/scripts/lsan.supp:print_suppressions=0"
# The first 5 of Resume.RandomKills' 12 seeded kill moments: ASan looks for memory errors in the
# save and resume paths, which 5 kills run through; the 20 at ASan's speed took 179 s of the pass.
export MAGICVO_RANDOM_KILLS=${MAGICVO_RANDOM_KILLS:-5}
# Not under ASan: the sweeps whose host code every other test runs too and whose point is the
# numbers, which the Release passes check: the 24 GEMM shapes against Eigen (the GEMM dispatch is
# Gemm.*'s under ASan) and the PyTorch parity steps (the training step is Trainer.*'s); and the
# tests whose point is the pages' commands and the installed tree (Docs.RunnableBlocks.*,
# Install.*: their time is Python, copies and a compiler, and the commands they run are the
# Trainer.*, Resume.*, Outputs.* and Footage.* tests' under ASan); the Python scripts' own
# tests (the conversion scripts' refusals; the PyTorch and ONNX export's predictions, where
# `magicvo predict` is Footage.*'s); evo's comparisons (their time is evo's Python; the reader and
# writer of TUM's format run under ASan in TumFormat.*); the four layouts' runs side by side (their
# point is equal numbers; the layouts' readers run under ASan in Layouts.EachGives*); the render along every KITTI trajectory (42 s under ASan:
# the same render code draws every synthetic sequence the other tests make); the exit with a cold
# kernel cache (38 s of compiling every kernel again; the exit path runs at every test's end); and
# two ranks against one process in double, whose point is its numbers (two ranks' host code runs
# under ASan in the other Distributed.* tests); and the Python package's suite (this tree builds no
# package: an ASan extension needs the runtime preloaded into Python; the library code it calls is
# what predict, train, metrics and gradcheck run under ASan in the other tests).
ctest --test-dir "$BUILD_DIR" --output-on-failure -j"$(nproc)" \
  -E '^((Shapes/GemmShapes|PyTorchParity|Docs\.RunnableBlocks|Install|Teardown|Evo|Python)\.|Inputs\.TheConversionScriptsRefuseNonFiniteWeightsAndWriteWholeFiles$|Export\.PyTorchAndOnnxPredictASequenceAsMagicvoDoes$|Synth\.TheRoadFollowsEveryKittiTrajectoryUpAndDown$|Distributed\.TwoRanksOfTwoWindowsTrainAsOneProcessOfFour$|Layouts\.EachTrainsAndEvaluatesAsTheKittiLayoutDoes$)' "$@"
