#!/usr/bin/env bash
# The README's main job. Until the trainer lands it sets up, lists the OpenCL devices and runs the
# speed check of the GEMM layer that everything else is built on.
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup.sh
BUILD_DIR=${MAGICVO_BUILD_DIR:-build}
"$BUILD_DIR"/magicvo devices
"$BUILD_DIR"/magicvo bench gemm
