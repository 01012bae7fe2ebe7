#!/usr/bin/env bash
# Renders the eleven KITTI odometry trajectories with ground truth (00-10) from a user's poses
# folder (KITTI's data_odometry_poses.zip, unpacked: POSES_DIR/00.txt ... 10.txt) as sequences in
# the KITTI layout, at the demo's size, and, given a checkpoint, scores it on the paper's test
# sequences (03, 05, 07, 09) beside the zero-motion and mean-motion baselines. These are rendered
# frames along KITTI's motion, not KITTI's images.
#   scripts/kitti_trajectories.sh POSES_DIR [CHECKPOINT.h5]
#   DATA=data/kitti-rendered WIDTH=192 HEIGHT=64 DEVICE=... scripts/kitti_trajectories.sh ...
set -euo pipefail
cd "$(dirname "$0")/.."
POSES_DIR=${1:?usage: scripts/kitti_trajectories.sh POSES_DIR [CHECKPOINT.h5]}
CHECKPOINT=${2:-}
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
RECIPE="v1 ${WIDTH}x${HEIGHT} KITTI poses 00-10 from $(cd "$POSES_DIR" && pwd), seed = id + 101"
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
if [ -n "$CHECKPOINT" ]; then
  "$MAGICVO" eval --checkpoint "$CHECKPOINT" --data "$DATA" --sequences 03,05,07,09 \
    --out "$(dirname "$CHECKPOINT")/eval-kitti-trajectories" "${DEVICE_ARGS[@]}"
fi
