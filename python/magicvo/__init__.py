"""MagicVO-CL from Python: train, load, predict and score learned monocular visual odometry on any
OpenCL device.

    import magicvo
    model = magicvo.load("runs/demo/best.h5")
    trajectory = model.predict("data/demo/sequences/05/image_2")   # a folder, a list of files,
    trajectory.to_kitti("05.txt")                                  # a video or a (N, H, W, 3) array
    magicvo.metrics("data/demo/poses/05.txt", trajectory.poses)

Every call is the one the `magicvo` command makes for the same job, and gives the same digits.
Errors are raised as magicvo.Error or one of its kinds (ConfigError, DataError, DeviceError,
CheckpointError), with the command's message. docs/python.md has a worked example.
"""
from __future__ import annotations

import json
import os
from dataclasses import dataclass
from typing import Any, Callable, Mapping, Optional, Sequence, Union

import numpy as np

from . import _core
from ._core import CheckpointError, ConfigError, DataError, Device, DeviceError, Error

__version__ = "0.4.0"
__all__ = [
    "CheckpointError", "ConfigError", "DataError", "Device", "DeviceError", "Error", "Model", "Trajectory",
    "devices", "gradcheck", "load", "metrics", "read_poses", "train",
]

PathLike = Union[str, "os.PathLike[str]"]
Poses = Union[PathLike, np.ndarray]


def devices() -> list[Device]:
    """The OpenCL devices, as `magicvo devices` lists them: .id ("P:D"), .name, .type ("GPU",
    "CPU" or "other"), .memory_bytes, .fp64 and more."""
    return _core.devices()


@dataclass(frozen=True)
class Trajectory:
    """A predicted trajectory: `relative` (N-1, 6) is each frame pair's motion (translation in the
    training data's units, then Euler angles in radians, as KITTI's poses define them), `poses`
    (N, 3, 4) the camera's poses composed from the identity, `times` each frame's time in seconds
    where the source gives one (a video; images named by time, as TUM's and EuRoC's), else None."""

    relative: np.ndarray
    poses: np.ndarray
    times: Optional[np.ndarray] = None

    def to_kitti(self, path: PathLike) -> None:
        """KITTI's poses file: 12 numbers a line (what the devkit and evo's `kitti` read)."""
        _core.write_poses(os.fspath(path), self.poses, [], "kitti")

    def to_tum(self, path: PathLike, timestamps: Optional[Sequence[float]] = None) -> None:
        """TUM's trajectory file: time tx ty tz qx qy qz qw a line (evo's `tum`). `timestamps`,
        one per pose in seconds, default to the frames' own times."""
        times = self.times if timestamps is None else np.asarray(timestamps, dtype=np.float64)
        if times is None:
            raise DataError(f"to_tum({os.fspath(path)!r}): the frames have no times; give timestamps, one per pose")
        if len(times) != len(self.poses):
            raise DataError(f"to_tum({os.fspath(path)!r}): {len(times)} timestamps for {len(self.poses)} poses")
        _core.write_poses(os.fspath(path), self.poses, [float(t) for t in times], "tum")


def _typed(value: str, text: bool) -> Any:
    if text:
        return value
    if value in ("true", "false"):
        return value == "true"
    try:
        return int(value)
    except ValueError:
        return float(value)


class Model:
    """A trained model on a device (magicvo.load)."""

    def __init__(self, checkpoint: PathLike, device: Optional[str] = None):
        self._core = _core.Model(os.fspath(checkpoint), device or "")
        self.checkpoint = os.fspath(checkpoint)
        config: dict[str, dict[str, Any]] = {}
        for key, value, text in self._core.config_items():
            section, name = key.split(".", 1)
            config.setdefault(section, {})[name] = _typed(value, text)
        self.config: dict[str, dict[str, Any]] = config
        """The run's configuration as the checkpoint holds it, every key: {"model": {...}, ...}."""

    @property
    def device(self) -> str:
        return self._core.device_name

    @property
    def input_size(self) -> tuple[int, int]:
        """(width, height) the frames are resized to, as in training."""
        return (self._core.input_width, self._core.input_height)

    @property
    def default_window(self) -> int:
        """Pairs per forward pass when predict is given none: train.inference_window, else data.steps."""
        return self._core.default_window

    def state_dict(self) -> dict[str, np.ndarray]:
        """Parameters and buffers under PyTorch's names (conv1.0.weight, lstm.weight_ih_l0, ...;
        float32, as on the device), and the model's constants input_mean, input_std, pose_mean and
        pose_std (float64): what scripts/export_torch.py's DeployedMagicVO loads."""
        return dict(self._core.state())

    def predict(self, frames: Union[PathLike, Sequence[PathLike], np.ndarray], window: Optional[int] = None,
                fps: Optional[float] = None) -> Trajectory:
        """The trajectory of `frames`, with no ground truth needed:
        - a uint8 array (N, H, W, 3) of RGB frames (read in place when C-contiguous);
        - a list of image files in order, or a folder of them (natural order: 2 before 10);
        - a video file, taken at `fps` (KITTI's 10 by default; every frame of a slower video).
        `window`: pairs per forward pass (None: the checkpoint's default; 0: all at once), as
        `magicvo predict --window`. Frames are resized as in training. The GIL is released."""
        w = -1 if window is None else int(window)
        if w < -1:
            raise ValueError(f"window={window}: give None, 0 or a number of pairs")
        if isinstance(frames, np.ndarray):
            if frames.dtype != np.uint8 or frames.ndim != 4 or frames.shape[3] != 3:
                raise DataError(f"predict: frames of dtype {frames.dtype} and shape {frames.shape}; "
                                "give uint8 RGB frames of shape (N, H, W, 3)")
            relative, poses, times = self._core.predict_pixels(np.ascontiguousarray(frames), w)
        elif isinstance(frames, (str, os.PathLike)):
            path = os.fspath(frames)
            if os.path.isdir(path):
                relative, poses, times = self._core.predict_files(_core.image_files_in(path), w)
            else:
                relative, poses, times = self._core.predict_video(path, w, fps)
        else:
            relative, poses, times = self._core.predict_files([os.fspath(f) for f in frames], w)
        return Trajectory(relative, poses, np.asarray(times, dtype=np.float64) if len(times) else None)


def load(checkpoint: PathLike, device: Optional[str] = None) -> Model:
    """A checkpoint written by training (best.h5, last.h5) on `device`: "P:D", part of its name,
    or None ($MAGICVO_DEVICE, else the first GPU, else the first device)."""
    return Model(checkpoint, device)


def read_poses(path: PathLike, format: str = "kitti") -> np.ndarray:
    """A trajectory file as poses (N, 3, 4): KITTI's 12 numbers a line, or TUM's (format="tum")."""
    return _core.read_poses(os.fspath(path), format)


def _poses(value: Poses) -> np.ndarray:
    if isinstance(value, (str, os.PathLike)):
        return read_poses(value)
    array = np.ascontiguousarray(value, dtype=np.float64)
    if array.ndim == 2 and array.shape[1] == 12:
        array = array.reshape(-1, 3, 4)
    if array.ndim != 3 or array.shape[1:] != (3, 4):
        raise DataError(f"poses of shape {np.shape(value)}; give (N, 3, 4) or (N, 12), or a KITTI poses file")
    return array


def metrics(gt: Poses, est: Poses, align: str = "none") -> dict[str, Any]:
    """The KITTI odometry errors of `est` against `gt`, as the devkit computes them (segments of
    100 to 800 m), with the ATE and per-frame errors: the dict `magicvo metrics --json` prints,
    key for key. Each is poses (N, 3, 4) or a KITTI poses file. `align`: none, scale, 6dof or 7dof,
    as kitti-odom-eval fits the estimate before every figure."""
    return json.loads(_core.metrics_json(_poses(gt), _poses(est), align))


def _yaml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        return repr(value)
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(json.dumps(str(v)) for v in value) + "]"
    return json.dumps(str(value))  # a JSON string is a YAML double-quoted scalar


def _config_text(config: Mapping[str, Mapping[str, Any]]) -> str:
    lines = []
    for section, keys in config.items():
        if not isinstance(keys, Mapping):  # the configuration's reader says what is wrong with it
            lines.append(f"{section}: {_yaml_value(keys)}")
            continue
        lines.append(f"{section}:")
        lines += [f"  {key}: {_yaml_value(value)}" for key, value in keys.items()]
    return "\n".join(lines) + "\n"


StepCallback = Callable[[int, float, float, float], Optional[bool]]


def train(config: Union[PathLike, Mapping[str, Mapping[str, Any]]], data: Optional[PathLike] = None,
          out: PathLike = "runs/train", resume: Optional[PathLike] = None, max_steps: Optional[int] = None,
          device: Optional[str] = None, on_step: Optional[StepCallback] = None, quiet: bool = True,
          overwrite: bool = False) -> dict[str, Any]:
    """`magicvo train`: a configuration (a YAML file, or a dict of its sections as Model.config
    gives it) trained on `data` (overriding data.root) into `out`, from `resume` (a checkpoint)
    when given, for at most `max_steps` steps. `on_step(step, loss, grad_norm, learning_rate)` is
    called after every step; returning False stops the run after that step with a checkpoint, as
    Ctrl-C (a notebook's interrupt) does. Returns the run's end: steps, epochs, last_checkpoint,
    best_checkpoint, interrupted, seconds. The GIL is released while it trains."""
    if isinstance(config, Mapping):
        path, text = "<dict>", _config_text(config)
    else:
        path, text = os.fspath(config), ""
    if max_steps is not None and max_steps < 1:
        raise ValueError(f"max_steps={max_steps}: give a positive number of steps, or None")

    callback = None
    if on_step is not None:
        def callback(step, loss, grad_norm, learning_rate, epoch):  # noqa: ARG001 (the documented callback has no epoch)
            return on_step(step, loss, grad_norm, learning_rate)
    return _core.train(path, text, os.fspath(data) if data else "", os.fspath(out),
                       os.fspath(resume) if resume else "", int(max_steps or 0), device or "", quiet, overwrite,
                       callback)


def gradcheck(layer: Optional[str] = None, float32: bool = False, device: Optional[str] = None) -> list[dict[str, Any]]:
    """`magicvo gradcheck`: every kernel's gradients (or `layer`'s) against central finite
    differences on `device`, in double where it has cl_khr_fp64 unless `float32`. One dict a
    checked tensor: layer, tensor, precision, checked, skipped, max_abs_error, max_rel_error,
    max_allowed, passed, conclusive."""
    return _core.gradcheck(layer or "", float32, device or "")
