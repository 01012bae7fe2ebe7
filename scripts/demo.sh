#!/usr/bin/env bash
# The README's main job. Until the trainer lands it sets up, lists the OpenCL devices, checks every
# kernel's gradients and measures the GEMM layer, the encoder and the Bi-LSTM.
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup.sh
BUILD_DIR=${MAGICVO_BUILD_DIR:-build}
"$BUILD_DIR"/magicvo devices
"$BUILD_DIR"/magicvo gradcheck
"$BUILD_DIR"/magicvo bench gemm
"$BUILD_DIR"/magicvo bench encoder
"$BUILD_DIR"/magicvo bench lstm
