#!/usr/bin/env bash
# The device check for a machine with a GPU, in one go (about 10 minutes): it finds the OpenCL
# drivers, fails loudly when PoCL's CPU device is all there is, builds, runs the test suite and
# `magicvo gradcheck` on the GPU, then `magicvo bench step` at the paper's size with PyTorch beside
# it (on the CPU: scripts/torch_magicvo.py has no CUDA path yet). Everything it prints also lands
# in $OUT/gpu-check.log (default: runs/gpu-check).
#   scripts/gpu-check.sh            # the first GPU OpenCL lists
#   DEVICE=rtx scripts/gpu-check.sh # or a device by index or name, as --device takes it
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${OUT:-runs/gpu-check}
mkdir -p "$OUT"
exec > >(tee "$OUT/gpu-check.log") 2>&1

echo "== OpenCL drivers (ICDs)"
shopt -s nullglob
icds=(/etc/OpenCL/vendors/*.icd)
for icd in "${icds[@]}"; do echo "$icd: $(cat "$icd")"; done
gpu_icds=()
for icd in "${icds[@]}"; do
  grep -qi pocl "$icd" || gpu_icds+=("$icd")
done
if [ ${#gpu_icds[@]} -eq 0 ]; then
  echo "gpu-check: FAILED: only PoCL is installed (${icds[*]:-no ICD at all}); no GPU driver to test." >&2
  echo "  NVIDIA: the driver's OpenCL ICD (libnvidia-opencl, e.g. Debian's nvidia-opencl-icd);" >&2
  echo "  AMD: ROCm's or Mesa's (rocm-opencl-icd, mesa-opencl-icd); Intel: intel-opencl-icd." >&2
  exit 1
fi

scripts/setup.sh
BUILD_DIR=${MAGICVO_BUILD_DIR:-build}
MAGICVO="$BUILD_DIR/magicvo"
"$MAGICVO" devices
if [ -z "${DEVICE:-}" ]; then
  DEVICE=$("$MAGICVO" devices | awk '$2 == "GPU" {print $1; exit}')
  [ -n "$DEVICE" ] || { echo "gpu-check: FAILED: an ICD is installed but OpenCL lists no GPU device" >&2; exit 1; }
fi
export MAGICVO_DEVICE=$DEVICE
echo "== device $DEVICE"

echo "== tests on $DEVICE"
ctest --test-dir "$BUILD_DIR" --output-on-failure -j"$(nproc)" --timeout 900 || status=$?
echo "== gradcheck on $DEVICE"
"$MAGICVO" gradcheck --device "$DEVICE" || status=$?

echo "== bench step at the paper's size on $DEVICE"
echo "(PyTorch's baseline runs on the CPU: scripts/torch_magicvo.py has no CUDA path yet)"
"$MAGICVO" bench step --device "$DEVICE" --config configs/paper.yaml --repeats 3 || status=$?
echo "gpu-check: done, status ${status:-0}; the log is $OUT/gpu-check.log"
exit "${status:-0}"
