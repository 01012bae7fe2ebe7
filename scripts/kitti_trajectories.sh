#!/usr/bin/env bash
# Renders the eleven KITTI odometry trajectories with ground truth (00-10) from a user's poses
# folder (KITTI's data_odometry_poses.zip, unpacked: POSES_DIR/00.txt ... 10.txt) as sequences in
# the KITTI layout, at the demo's size, and, given a checkpoint, scores it on the paper's test
# sequences (03, 05, 07, 09) beside the zero-motion and mean-motion baselines. These are rendered
# frames along KITTI's motion, not KITTI's images. With --train it runs the paper's split as a
# benchmark: configs/kitti_split.yaml trains on the renders of 00, 02, 04, 06, 08 and 10 (about 20
# minutes on two CPU cores), and its last checkpoint is scored the same way.
#   scripts/kitti_trajectories.sh POSES_DIR [CHECKPOINT.h5]
#   scripts/kitti_trajectories.sh --train POSES_DIR          (into $OUT, default runs/kitti-split)
#   DATA=data/kitti-rendered WIDTH=192 HEIGHT=64 DEVICE=... scripts/kitti_trajectories.sh ...
set -euo pipefail
cd "$(dirname "$0")/.."
USAGE="usage: scripts/kitti_trajectories.sh [--train] POSES_DIR [CHECKPOINT.h5]"
TRAIN=0
[ "${1:-}" = "--train" ] && { TRAIN=1; shift; }
POSES_DIR=${1:?$USAGE}
CHECKPOINT=${2:-}
[ "$TRAIN" = 1 ] && [ -n "$CHECKPOINT" ] && { echo "kitti_trajectories: --train makes its own checkpoint; $USAGE" >&2; exit 1; }
DATA=${DATA:-data/kitti-rendered}
WIDTH=${WIDTH:-192}
HEIGHT=${HEIGHT:-64}
MAGICVO="${MAGICVO_BUILD_DIR:-build}/magicvo"
DEVICE_ARGS=()
[ -n "${DEVICE:-}" ] && DEVICE_ARGS=(--device "$DEVICE")
[ -x "$MAGICVO" ] || scripts/setup.sh
for i in $(seq 0 10); do
  id=$(printf %02d "$i")
  [ -f "$POSES_DIR/$id.txt" ] || { echo "kitti_trajectories: $POSES_DIR/$id.txt is missing (KITTI's poses 00-10)" >&2; exit 1; }
done

# Rendered once per recipe; a marker records how.
RECIPE="v2 ${WIDTH}x${HEIGHT} KITTI poses 00-10 from $(cd "$POSES_DIR" && pwd), seed = id + 101"
if [ "$(cat "$DATA/.rendered" 2>/dev/null)" != "$RECIPE" ]; then
  rm -rf "$DATA"
  for i in $(seq 0 10); do
    id=$(printf %02d "$i")
    "$MAGICVO" synth --out "$DATA" --sequence "$id" --poses "$POSES_DIR/$id.txt" --frames 100000 \
      --seed $((i + 101)) --width "$WIDTH" --height "$HEIGHT"
  done
  echo "$RECIPE" > "$DATA/.rendered"
fi
"$MAGICVO" data check --data "$DATA"
if [ "$TRAIN" = 1 ]; then
  OUT=${OUT:-runs/kitti-split}
  [ "$WIDTH" = 192 ] && [ "$HEIGHT" = 64 ] || { echo "kitti_trajectories: --train needs the 192x64 renders configs/kitti_split.yaml reads" >&2; exit 1; }
  rm -rf "$OUT"
  "$MAGICVO" train --config configs/kitti_split.yaml --data "$DATA" --out "$OUT" "${DEVICE_ARGS[@]}"
  CHECKPOINT="$OUT/last.h5"  # the split has no validation sequences, so no best.h5
fi
if [ -n "$CHECKPOINT" ]; then
  "$MAGICVO" eval --checkpoint "$CHECKPOINT" --data "$DATA" --sequences 03,05,07,09 \
    --out "$(dirname "$CHECKPOINT")/eval-kitti-trajectories" "${DEVICE_ARGS[@]}"
fi
