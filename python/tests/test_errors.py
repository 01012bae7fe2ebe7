"""Each exception class, with the command's message."""
import pytest

import magicvo
from conftest import ROOT, cli


def test_kinds_share_one_base():
    for kind in (magicvo.ConfigError, magicvo.DataError, magicvo.DeviceError, magicvo.CheckpointError):
        assert issubclass(kind, magicvo.Error) and kind.__module__ == "magicvo"
    assert issubclass(magicvo.Error, Exception)


def test_config_error_names_key_file_and_line(tmp_path, dataset):
    text = (ROOT / "configs" / "tiny.yaml").read_text().replace("lstm_hidden: 16", "lstm_hidden: sixteen")
    line = text.splitlines().index("  lstm_hidden: sixteen") + 1
    config = tmp_path / "bad.yaml"
    config.write_text(text)
    with pytest.raises(magicvo.ConfigError) as caught:
        magicvo.train(config, data=dataset, out=tmp_path / "run")
    error = caught.value
    assert (error.key, error.file, error.line) == ("model.lstm_hidden", str(config), line)
    command = cli("train", "--config", config, "--data", dataset, "--out", tmp_path / "run2", check=False)
    assert command.returncode == 1 and command.stderr.strip() == f"error: {error}"
    # A dict's keys are named too; its lines are the text it becomes.
    with pytest.raises(magicvo.ConfigError) as caught:
        magicvo.train({"model": {"lstm_hiden": 8}}, data=dataset, out=tmp_path / "run3")
    assert caught.value.key == "model.lstm_hiden" and caught.value.file == "<dict>"
    with pytest.raises(magicvo.ConfigError) as caught:
        magicvo.train({}, data=dataset, out=tmp_path / "run4")
    assert caught.value.key is None and "no settings" in str(caught.value)


def test_data_error(tmp_path):
    poses = tmp_path / "poses.txt"
    poses.write_text("1 0 0 0 0 1 0 0 0 0 1 0\n1 0 0 0 0 1 0 0 0 0 1\n")
    with pytest.raises(magicvo.DataError, match=f"{poses}:2: 11 fields"):
        magicvo.read_poses(poses)
    command = cli("metrics", "--gt", poses, "--est", poses, check=False)
    assert f"{poses}:2: 11 fields" in command.stderr


def test_data_error_of_predict(checkpoint, tmp_path):
    (tmp_path / "one.png").write_bytes(b"not a png")
    with pytest.raises(magicvo.DataError):
        magicvo.load(checkpoint).predict([str(tmp_path / "one.png")])


def test_device_error(checkpoint):
    with pytest.raises(magicvo.DeviceError, match="no-such-device"):
        magicvo.load(checkpoint, device="no-such-device")


def test_checkpoint_error(tmp_path, checkpoint):
    fake = tmp_path / "fake.h5"
    fake.write_text("not HDF5")
    with pytest.raises(magicvo.CheckpointError, match="fake.h5"):
        magicvo.load(fake)
    with pytest.raises(magicvo.CheckpointError, match="missing.h5"):
        magicvo.load(tmp_path / "missing.h5")
    command = cli("predict", "--checkpoint", fake, "--images", tmp_path, "--out", tmp_path / "p.txt", check=False)
    assert command.returncode == 1
