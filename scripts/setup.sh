#!/usr/bin/env bash
# Installs every Debian package the build, the tests and the demo need (only when one is missing),
# then configures and builds a Release build in build/. Safe to run again: it does only what is left.
set -euo pipefail
cd "$(dirname "$0")/.."

PACKAGES=(
  cmake g++ make pkg-config
  pocl-opencl-icd ocl-icd-opencl-dev opencl-headers opencl-clhpp-headers clinfo
  libclblast-dev libeigen3-dev libopencv-dev libhdf5-dev
  googletest libgtest-dev libcli11-dev libfmt-dev nlohmann-json3-dev libyaml-cpp-dev libopenblas-dev
  openmpi-bin libopenmpi-dev   # data-parallel training (mpirun -np N magicvo train)
  oclgrind                     # the second OpenCL implementation, which checks every access (scripts/oclgrind.sh)
  python3-torch python3-h5py python3-numpy python3-yaml python3-venv  # PyTorch parity, export, `bench step`'s baseline
)

missing=()
for package in "${PACKAGES[@]}"; do
  dpkg-query -W -f='${Status}' "$package" 2>/dev/null | grep -q "install ok installed" || missing+=("$package")
done
if [ ${#missing[@]} -gt 0 ]; then
  echo "setup: installing ${missing[*]}"
  SUDO=""
  if [ "$(id -u)" -ne 0 ]; then
    command -v sudo >/dev/null || { echo "setup: need root (or sudo) to install: ${missing[*]}" >&2; exit 1; }
    SUDO=sudo
  fi
  $SUDO apt-get update
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y --no-install-recommends "${missing[@]}"
fi

# ONNX Runtime (PyPI; not in Debian), for the ONNX export's test: a virtual environment beside the
# tree that sees Debian's PyTorch. Without it that test says so (and fails where a full run is required).
VENV=.venv-onnx
if [ ! -x "$VENV/bin/python" ] || ! "$VENV/bin/python" -c 'import onnxruntime' 2>/dev/null; then
  if /usr/bin/python3 -m venv --system-site-packages "$VENV" && "$VENV/bin/pip" install -q 'onnxruntime>=1.16'; then
    echo "setup: onnxruntime installed in $VENV"
  else
    echo "setup: could not install onnxruntime from PyPI into $VENV (the ONNX test needs it)" >&2
  fi
fi

# evo (PyPI), an independent implementation of the trajectory metrics and formats that the tests
# compare `magicvo metrics` and the TUM and KITTI outputs with. A venv of its own: evo brings NumPy 2,
# which Debian's PyTorch beside it in the other venv was not built for.
EVO_VENV=.venv-evo
if [ ! -x "$EVO_VENV/bin/evo_ape" ]; then
  if /usr/bin/python3 -m venv "$EVO_VENV" && "$EVO_VENV/bin/pip" install -q 'evo==1.38.1'; then
    echo "setup: evo installed in $EVO_VENV"
  else
    echo "setup: could not install evo from PyPI into $EVO_VENV (the Evo tests need it)" >&2
  fi
fi

# The Python package's build and test tools (PyPI): nanobind and scikit-build-core build it, NumPy
# carries its arrays, pytest and h5py run its suite (python/tests). A venv of its own, as a user's.
PY_VENV=.venv-python
PY_PACKAGES=(nanobind==2.15.0 scikit-build-core==1.2.1 numpy==2.4.6 pytest==9.2.0 h5py==3.15.1)
if [ ! -x "$PY_VENV/bin/python" ] || ! "$PY_VENV/bin/python" -c 'import nanobind, numpy, pytest, h5py' 2>/dev/null; then
  if /usr/bin/python3 -m venv "$PY_VENV" && "$PY_VENV/bin/pip" install -q "${PY_PACKAGES[@]}"; then
    echo "setup: ${PY_PACKAGES[*]} installed in $PY_VENV"
  else
    echo "setup: could not install ${PY_PACKAGES[*]} from PyPI into $PY_VENV (the Python package needs them)" >&2
  fi
fi
PYTHON_OPTION=()
[ -x "$PY_VENV/bin/python" ] && "$PY_VENV/bin/python" -c 'import nanobind' 2>/dev/null \
  && PYTHON_OPTION=(-DMAGICVO_PYTHON="$PWD/$PY_VENV/bin/python")

[ "${MAGICVO_SKIP_BUILD:-0}" = 1 ] && exit 0  # packages only (scripts/asan.sh builds its own tree)
BUILD_DIR=${MAGICVO_BUILD_DIR:-build}
cmake -S . -B "$BUILD_DIR" -DCMAKE_BUILD_TYPE=Release "${PYTHON_OPTION[@]}"
cmake --build "$BUILD_DIR" -j"$(nproc)"
