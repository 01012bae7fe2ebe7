"""Fixtures of the Python package's tests: the `magicvo` command of the same build (the reference
every test compares the package with), a small rendered dataset and a checkpoint trained on it by
the command. scripts/test.sh runs them with the build's package on PYTHONPATH; MAGICVO_BUILD_DIR
names another build folder."""
import os
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
BUILD = Path(os.environ.get("MAGICVO_BUILD_DIR", ROOT / "build")).resolve()


def cli(*args, check=True, **kwargs):
    """The command of this build, its output returned; a failure shows what it printed."""
    result = subprocess.run([str(BUILD / "magicvo"), *map(str, args)], capture_output=True, text=True, **kwargs)
    if check and result.returncode != 0:
        raise AssertionError(f"magicvo {' '.join(map(str, args))} exited {result.returncode}:\n"
                             f"{result.stdout}\n{result.stderr}")
    return result


@pytest.fixture(scope="session")
def dataset(tmp_path_factory):
    """configs/tiny.yaml's three sequences (train 00, validate 01, test 02), rendered at 160x80 so
    that frames are resized to the model's 128x64 as real footage is."""
    root = tmp_path_factory.mktemp("data")
    for seed, sequence in enumerate(["00", "01", "02"], start=3):
        cli("synth", "--out", root, "--sequence", sequence, "--frames", 14, "--seed", seed, "--width", 160,
            "--height", 80)
    return root


@pytest.fixture(scope="session")
def checkpoint(dataset, tmp_path_factory):
    """Three steps of configs/tiny.yaml, trained by the command."""
    out = tmp_path_factory.mktemp("run")
    cli("train", "--config", ROOT / "configs/tiny.yaml", "--data", dataset, "--out", out, "--max-steps", 3, "--quiet")
    return out / "last.h5"
