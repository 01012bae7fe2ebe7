#!/usr/bin/env bash
# Data-parallel training on this machine, side by side: one process, then N ranks under mpirun
# (`magicvo bench ranks`), each step of the same global batch. Prints each run's table and the
# ranks' throughput against one process.
#   scripts/bench_ranks.sh [CONFIG] [RANKS] [REPEATS] [magicvo bench ranks options...]
#   (defaults: configs/demo.yaml 2 5; e.g. --bucket-mb 1 --batch 2)
set -euo pipefail
cd "$(dirname "$0")/.."
CONFIG=${1:-configs/demo.yaml}
RANKS=${2:-2}
REPEATS=${3:-5}
shift $(( $# < 3 ? $# : 3 ))
BUILD_DIR=${MAGICVO_BUILD_DIR:-build}
MPIRUN=(mpirun -np "$RANKS" --oversubscribe)
[ "$(id -u)" -eq 0 ] && export OMPI_ALLOW_RUN_AS_ROOT=1 OMPI_ALLOW_RUN_AS_ROOT_CONFIRM=1
one=$("$BUILD_DIR"/magicvo bench ranks --config "$CONFIG" --repeats "$REPEATS" --json "$@")
many=$("${MPIRUN[@]}" "$BUILD_DIR"/magicvo bench ranks --config "$CONFIG" --repeats "$REPEATS" --json "$@" | grep '^{')
python3 - "$one" "$many" <<'PY'
import json, sys
one, many = json.loads(sys.argv[1]), json.loads(sys.argv[2])
print(f"{one['config']}: global batch {one['global_batch']} (T={one['steps']}), {one['gradients']} gradients, "
      f"{many['buckets']} buckets, on {one['device']}")
print(f"{'':<24}{'step (s)':>10}{'pairs/s':>10}{'summing (s)':>13}{'not hidden (s)':>16}{'share':>8}")
base = one['modes']['one process']
print(f"{'1 process':<24}{base['step_seconds']:>10.4f}{base['pairs_per_second']:>10.1f}{'-':>13}{'-':>16}{'-':>8}")
for name, m in many['modes'].items():
    print(f"{str(many['ranks']) + ' ranks, ' + name:<24}{m['step_seconds']:>10.4f}{m['pairs_per_second']:>10.1f}"
          f"{m['exchange_seconds']:>13.4f}{m['exposed_seconds']:>16.4f}{100 * m['exposed_seconds'] / m['step_seconds']:>7.1f}%")
on, off = many['modes']['overlap on'], many['modes']['overlap off']
print(f"throughput of {many['ranks']} ranks against 1 process: {on['pairs_per_second'] / base['pairs_per_second']:.2f}x "
      f"(overlap on), {off['pairs_per_second'] / base['pairs_per_second']:.2f}x (off); "
      f"overlap's step time: {on['step_seconds'] / off['step_seconds']:.3f}x of exchanging after backward")
PY
