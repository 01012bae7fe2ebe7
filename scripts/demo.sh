#!/usr/bin/env bash
# The README's main job, on a fresh machine: set-up and build, render the default dataset (KITTI
# layout, generated car trajectories: 16 sequences for training, 04-05 held out), train the demo
# configuration on the default OpenCL device (PoCL on a CPU-only machine; 10-25 minutes on two
# cores), evaluate on the held-out sequences and print the Table-2-style result beside the
# zero-motion and mean-motion baselines. Everything lands in one folder, named at the end.
#   OUT=runs/demo DEVICE=... POSES=path/to/kitti/poses scripts/demo.sh   (POSES: optional)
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
# Sequence XX is rendered from seed XX + 1; 04 and 05 are the held-out ones (configs/demo.yaml).
RECIPE="v6 192x64 train 00-03,06-17 x 800 frames, held out 04-05 x 600 frames, seed = id + 1 (urban, residential and highway roads; bends, slow driving; corners taken slowly, the camera ahead of the axle; its mounting, squat, lean out of turns and the road's camber)"
if [ "$(cat "$DATA/.rendered" 2>/dev/null)" != "$RECIPE" ]; then
  rm -rf "$DATA"
  for i in $(seq 0 17); do
    frames=800
    [ "$i" = 4 ] || [ "$i" = 5 ] && frames=600
    "$MAGICVO" synth --out "$DATA" --sequence "$(printf %02d "$i")" --frames "$frames" --seed $((i + 1)) \
      --width 192 --height 64
  done
  echo "$RECIPE" > "$DATA/.rendered"
fi
"$MAGICVO" data check --data "$DATA"

rm -rf "$OUT"
"$MAGICVO" train --config configs/demo.yaml --data "$DATA" --out "$OUT" "${DEVICE_ARGS[@]}"
"$MAGICVO" eval --checkpoint "$OUT/best.h5" --data "$DATA" --sequences 04,05 --out "$OUT/eval" "${DEVICE_ARGS[@]}"
# Along real KITTI motion, when a poses folder is given (KITTI's data_odometry_poses.zip, unpacked):
# 03, 05, 07 and 09 rendered along their ground truth, scored in $OUT/eval-kitti-trajectories.
if [ -n "${POSES:-}" ]; then
  DEVICE="${DEVICE:-}" scripts/kitti_trajectories.sh "$POSES" "$OUT/best.h5"
fi
echo "main job done: checkpoints, logs, loss.png and eval/ (trajectories, plots, results.json) are in $OUT"
