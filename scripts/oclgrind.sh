#!/usr/bin/env bash
# The second OpenCL implementation: Oclgrind (Debian's `oclgrind`), a simulator that checks every
# work-item's memory accesses. Under `oclgrind --data-races --uninitialized --check-api`:
#   - every layer's gradient check, in double (encoder_small for the encoder: the full case takes
#     over 15 minutes there);
#   - a tiny model's training steps with a small GPU's limits (--max-wgsize 64,
#     --local-mem-size 16384), a resume without them, and eval.
# Each run writes its own log; the lane fails if a log holds anything (a report) or a run fails.
# Oclgrind's device type has both the CPU and the GPU bit, so gemm.backend auto takes the host's
# BLAS there (through mapped buffers), as on PoCL. CLBlast's kernels (a GPU's GEMMs) are not in
# the lane: the small-GPU run with MAGICVO_GEMM_BACKEND=clblast was clean too, but took 399 s
# against 142; test.sh's second pass runs them on PoCL with work-groups of 64.
# Oclgrind 21.10's faults that the library works around there (docs/testing.md, with their
# reproductions in tests/scripts/oclgrind_*.c): its uninitialised-value shadow is replaced at each
# host write or write-only map by one of that write's size, and a new buffer keeps the shadow of the
# released one whose slot it takes; it cannot run LLVM's `freeze`; and it crashes on shuffles with
# undefined lanes.
# Usage: scripts/oclgrind.sh [build dir]; MAGICVO_OCLGRIND_LOGS=DIR keeps the logs there.
set -euo pipefail
cd "$(dirname "$0")/.."
BUILD_DIR=${1:-${MAGICVO_BUILD_DIR:-build}}
MAGICVO=$(realpath "$BUILD_DIR/magicvo")
command -v oclgrind >/dev/null || { echo "oclgrind: not installed (apt-get install oclgrind)" >&2; exit 1; }
work=$(mktemp -d "${TMPDIR:-/tmp}/magicvo-oclgrind.XXXXXX")
trap 'rm -rf "$work"' EXIT
logs=${MAGICVO_OCLGRIND_LOGS:-$work/logs}
mkdir -p "$logs"
checks=(--data-races --uninitialized --check-api)
failed=0

# run NAME [--limits] command...: the command under Oclgrind, its output in NAME.out, Oclgrind's
# reports in NAME.log. --limits: a small GPU's (work-groups of at most 64, 16 KiB of local memory).
run() {
  local name=$1; shift
  local extra=()
  if [ "${1:-}" = --limits ]; then extra+=(--max-wgsize 64 --local-mem-size 16384); shift; fi
  local start=$SECONDS
  if ! oclgrind "${checks[@]}" "${extra[@]}" --log "$logs/$name.log" "$@" > "$logs/$name.out" 2>&1; then
    echo "oclgrind: $name FAILED (exit status; its output: $logs/$name.out)"; tail -20 "$logs/$name.out"; failed=1
  elif [ -s "$logs/$name.log" ]; then
    echo "oclgrind: $name: Oclgrind reported (see $logs/$name.log):"; head -40 "$logs/$name.log"; failed=1
  else
    echo "oclgrind: $name: clean ($((SECONDS - start)) s${extra[*]:+, ${extra[*]}})"
  fi
}

# Oclgrind's device is its only one: select it by name.
export MAGICVO_DEVICE=Oclgrind
layers=$("$MAGICVO" gradcheck --help | sed -n 's/.*check only this layer (\(.*\)).*/\1/p' | tr -d ,)
case " $layers " in
  *" encoder_small "*) ;;
  *) echo "oclgrind: FAILED: no layer list in \`magicvo gradcheck --help\` (found '$layers')" >&2; exit 1 ;;
esac
# The runs go in two queues side by side, each about half of the time: the gradient checks in one;
# in the other the tiny model's training with a small GPU's limits, its resume without them, and
# eval (each needs the one before). Eval's forward passes are predict's too (predict_sequence), so
# predict is not run again here. Each queue prints its own lines, then they are shown in order.
# The LSTM's and batch norm's checks (about 20 s) run in the training queue, the shorter one.
second_queue_layers=" lstm batch_norm "
gradient_checks() {
  for layer in $layers; do
    [ "$layer" = encoder ] && continue  # encoder_small stands for it
    case $second_queue_layers in *" $layer "*) continue ;; esac
    run "gradcheck-$layer" "$MAGICVO" gradcheck --layer "$layer"
  done
  return $failed
}

# A tiny model: two short sequences, two steps with a small GPU's limits, a resume for one more
# without them, eval; then the layers of second_queue_layers.
training_runs() {
  run train-small-gpu --limits "$MAGICVO" train --quiet --config "$config" --out "$work/run" --max-steps 2
  run resume "$MAGICVO" train --quiet --config "$config" --out "$work/run" --max-steps 1 --resume "$work/run/last.h5"
  run eval "$MAGICVO" eval --checkpoint "$work/run/last.h5" --sequences 01 --out "$work/eval"
  for layer in $second_queue_layers; do run "gradcheck-$layer" "$MAGICVO" gradcheck --layer "$layer"; done
  return $failed
}

data=$work/data
"$MAGICVO" synth -o "$data" -s 00 -n 16 --seed 1 --width 128 --height 64 >/dev/null
"$MAGICVO" synth -o "$data" -s 01 -n 10 --seed 2 --width 128 --height 64 >/dev/null
config=$work/tiny.yaml
sed -e "s|root: data/tiny.*|root: $data|" configs/tiny.yaml > "$config"
start=$SECONDS
gradient_checks > "$work/queue-checks.txt" 2>&1 & checks_pid=$!
training_runs > "$work/queue-training.txt" 2>&1 & training_pid=$!
wait $checks_pid || failed=1
wait $training_pid || failed=1
cat "$work/queue-checks.txt" "$work/queue-training.txt"
echo "oclgrind: both queues done in $((SECONDS - start)) s"
[ $failed = 0 ] && echo "oclgrind: every run clean" || { echo "oclgrind: FAILED"; exit 1; }
