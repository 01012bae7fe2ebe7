#!/usr/bin/env bash
# Renders the eleven KITTI odometry trajectories with ground truth (00-10) from a user's poses
# folder (KITTI's data_odometry_poses.zip, unpacked: POSES_DIR/00.txt ... 10.txt) as sequences in
# the KITTI layout, at the demo's size, and, given a checkpoint, scores it on the paper's test
# sequences (03, 05, 07, 09) beside the zero-motion and mean-motion baselines. These are rendered
# frames along KITTI's motion, not KITTI's images. With --train it runs the paper's split as a
# benchmark: configs/kitti_split.yaml trains on the renders of 00, 02, 04, 06, 08 and 10 (about 20
# minutes on two CPU cores), and its last checkpoint is scored the same way. SPLIT picks another
# protocol's split: deepvo (configs/kitti_deepvo_split.yaml: train 00, 01, 02, 08, 09; test 03-07,
# 10) or selfsup (configs/kitti_selfsup_split.yaml: train 00-08; test 09, 10, scored after a 7-DoF
# alignment, as kitti-odom-eval scores the self-supervised methods).
#   scripts/kitti_trajectories.sh POSES_DIR [CHECKPOINT.h5]
#   scripts/kitti_trajectories.sh --train POSES_DIR          (into $OUT, default runs/kitti-split)
#   SPLIT=paper|deepvo|selfsup DATA=data/kitti-rendered WIDTH=192 HEIGHT=64 DEVICE=... scripts/kitti_trajectories.sh ...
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
case "${SPLIT:=paper}" in
  paper) CONFIG=configs/kitti_split.yaml TEST=03,05,07,09 ALIGN=none ;;
  deepvo) CONFIG=configs/kitti_deepvo_split.yaml TEST=03,04,05,06,07,10 ALIGN=none ;;
  selfsup) CONFIG=configs/kitti_selfsup_split.yaml TEST=09,10 ALIGN=7dof ;;
  *) echo "kitti_trajectories: SPLIT is '$SPLIT': use paper, deepvo or selfsup" >&2; exit 1 ;;
esac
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
  OUT=${OUT:-runs/kitti-split$([ "$SPLIT" = paper ] || echo "-$SPLIT")}
  [ "$WIDTH" = 192 ] && [ "$HEIGHT" = 64 ] || { echo "kitti_trajectories: --train needs the 192x64 renders $CONFIG reads" >&2; exit 1; }
  rm -rf "$OUT"
  "$MAGICVO" train --config "$CONFIG" --data "$DATA" --out "$OUT" "${DEVICE_ARGS[@]}"
  CHECKPOINT="$OUT/last.h5"  # the split has no validation sequences, so no best.h5
fi
if [ -n "$CHECKPOINT" ]; then
  "$MAGICVO" eval --checkpoint "$CHECKPOINT" --data "$DATA" --sequences "$TEST" --align "$ALIGN" \
    --out "$(dirname "$CHECKPOINT")/eval-kitti-trajectories" "${DEVICE_ARGS[@]}"
fi
