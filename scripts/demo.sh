#!/usr/bin/env bash
# The README's main job, on a fresh machine: set-up and build, render the default dataset (KITTI
# layout, generated car trajectories: sequences 00-03 for training, 04-05 held out), train the demo
# configuration on the default OpenCL device (PoCL on a CPU-only machine; about 20 minutes on two
# cores), evaluate on the held-out sequences and print the Table-2-style result beside the
# zero-motion and mean-motion baselines. Everything lands in one folder, named at the end.
#   OUT=runs/demo DEVICE=... scripts/demo.sh
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup.sh
BUILD_DIR=${MAGICVO_BUILD_DIR:-build}
MAGICVO="$BUILD_DIR/magicvo"
DATA=${DATA:-data/demo}
OUT=${OUT:-runs/demo}
DEVICE_ARGS=()
[ -n "${DEVICE:-}" ] && DEVICE_ARGS=(--device "$DEVICE")

"$MAGICVO" devices "${DEVICE_ARGS[@]}"

# The dataset: rendered once; a marker records how, so a changed recipe renders again.
RECIPE="v1 192x64 train 00-03 x 800 frames seeds 1-4, held out 04-05 x 600 frames seeds 5-6"
if [ "$(cat "$DATA/.rendered" 2>/dev/null)" != "$RECIPE" ]; then
  rm -rf "$DATA"
  for i in 0 1 2 3; do
    "$MAGICVO" synth --out "$DATA" --sequence "0$i" --frames 800 --seed $((i + 1)) --width 192 --height 64
  done
  for i in 4 5; do
    "$MAGICVO" synth --out "$DATA" --sequence "0$i" --frames 600 --seed $((i + 1)) --width 192 --height 64
  done
  echo "$RECIPE" > "$DATA/.rendered"
fi
"$MAGICVO" data check --data "$DATA"

rm -rf "$OUT"
"$MAGICVO" train --config configs/demo.yaml --data "$DATA" --out "$OUT" "${DEVICE_ARGS[@]}"
"$MAGICVO" eval --checkpoint "$OUT/best.h5" --data "$DATA" --sequences 04,05 --out "$OUT/eval" "${DEVICE_ARGS[@]}"
echo "main job done: checkpoints, logs, loss.png and eval/ (trajectories, plots, results.json) are in $OUT"
