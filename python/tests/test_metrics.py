"""magicvo.metrics against `magicvo metrics --json`: the same dict, key for key, for every
alignment, from arrays and from files."""
import json

import numpy as np
import pytest

import magicvo
from conftest import cli


def drive(frames=1200, seed=0):
    """A car's trajectory in KITTI's camera frame (x right, y down, z forward): about 1 m a frame,
    turning slowly, long enough for the devkit's segments of 100 to 800 m."""
    rng = np.random.default_rng(seed)
    yaw = np.cumsum(0.01 * np.sin(np.arange(frames) / 80.0) + 0.001 * rng.standard_normal(frames))
    poses = np.zeros((frames, 3, 4))
    position = np.zeros(3)
    for i, a in enumerate(yaw):
        r = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
        position = position + r @ np.array([0.0, 0.0, 1.0 + 0.1 * np.sin(i / 50.0)])
        poses[i, :, :3], poses[i, :, 3] = r, position
    return poses


def estimate_of(gt, seed=1):
    """gt with a scale error and a drifting heading: every alignment changes the figures."""
    rng = np.random.default_rng(seed)
    est = gt.copy()
    drift = np.cumsum(2e-4 + 1e-4 * rng.standard_normal(len(gt)))
    for i, a in enumerate(drift):
        r = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
        est[i, :, :3] = r @ gt[i, :, :3]
        est[i, :, 3] = 1.08 * (r @ gt[i, :, 3])
    return est


def write_kitti(path, poses):
    np.savetxt(path, poses.reshape(len(poses), 12), fmt="%.12e")


@pytest.mark.parametrize("align", ["none", "scale", "6dof", "7dof"])
def test_metrics_are_the_commands_json(tmp_path, align):
    gt = drive()
    est = estimate_of(gt)
    write_kitti(tmp_path / "gt.txt", gt)
    write_kitti(tmp_path / "est.txt", est)
    expected = json.loads(cli("metrics", "--gt", tmp_path / "gt.txt", "--est", tmp_path / "est.txt", "--align", align,
                              "--json").stdout)
    from_files = magicvo.metrics(tmp_path / "gt.txt", str(tmp_path / "est.txt"), align=align)
    assert from_files == expected
    # Arrays of the files' numbers give the same figures; (N, 12) rows as well as (N, 3, 4).
    gt_read, est_read = magicvo.read_poses(tmp_path / "gt.txt"), magicvo.read_poses(tmp_path / "est.txt")
    assert magicvo.metrics(gt_read, est_read.reshape(-1, 12), align=align) == expected
    assert expected["segments"] > 0 and expected["t_rel_percent"] > 0
    assert expected["alignment"] == align


def test_alignment_changes_the_figures(tmp_path):
    gt = drive()
    est = estimate_of(gt)
    none, sim3 = magicvo.metrics(gt, est), magicvo.metrics(gt, est, align="7dof")
    assert sim3["ate_m"] < none["ate_m"]
    assert sim3["scale"] == pytest.approx(1 / 1.08, rel=0.05)


def test_bad_input_is_refused(tmp_path):
    gt = drive(200)
    with pytest.raises(magicvo.Error, match="align is 'sim3'"):
        magicvo.metrics(gt, gt, align="sim3")
    with pytest.raises(magicvo.DataError, match=r"shape \(200, 3, 3\)"):
        magicvo.metrics(gt, gt[:, :, :3])
    with pytest.raises(magicvo.Error, match="ground truth has 200 poses, the estimate 199"):
        magicvo.metrics(gt, gt[1:])
