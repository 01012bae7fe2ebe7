"""magicvo.train against `magicvo train`: the same steps give the same checkpoint, bitwise, from a
file or a dict, fresh and resumed; on_step and Ctrl-C stop a run after a step with a checkpoint."""
import os
import signal
import time

import numpy as np
import pytest

import magicvo
from conftest import ROOT, cli

TINY = ROOT / "configs" / "tiny.yaml"


def assert_same_weights(a, b):
    sa, sb = magicvo.load(a).state_dict(), magicvo.load(b).state_dict()
    assert sorted(sa) == sorted(sb)
    for name in sa:
        np.testing.assert_array_equal(sa[name], sb[name], err_msg=name)


def test_two_steps_and_their_resume_are_the_commands(dataset, tmp_path):
    cli("train", "--config", TINY, "--data", dataset, "--out", tmp_path / "cli", "--max-steps", 2, "--quiet")
    result = magicvo.train(TINY, data=dataset, out=tmp_path / "py", max_steps=2)
    assert result["steps"] == 2 and result["interrupted"]
    assert_same_weights(tmp_path / "cli" / "last.h5", tmp_path / "py" / "last.h5")

    cli("train", "--config", TINY, "--data", dataset, "--out", tmp_path / "cli2", "--resume",
        tmp_path / "cli" / "last.h5", "--max-steps", 2, "--quiet")
    resumed = magicvo.train(TINY, data=dataset, out=tmp_path / "py2", resume=tmp_path / "py" / "last.h5", max_steps=2)
    assert resumed["steps"] == 4
    assert_same_weights(tmp_path / "cli2" / "last.h5", tmp_path / "py2" / "last.h5")


def test_a_dict_trains_as_its_file(dataset, tmp_path, checkpoint):
    config = magicvo.load(checkpoint).config  # every key, as tiny.yaml with --max-steps 3 made it
    config["train"]["max_steps"] = 2
    magicvo.train(config, data=dataset, out=tmp_path / "dict")
    cli("train", "--config", TINY, "--data", dataset, "--out", tmp_path / "file", "--max-steps", 2, "--quiet")
    assert_same_weights(tmp_path / "file" / "last.h5", tmp_path / "dict" / "last.h5")


def test_on_step_sees_every_step_and_false_stops_with_a_checkpoint(dataset, tmp_path):
    seen = []

    def on_step(step, loss, grad_norm, learning_rate):
        seen.append((step, loss, grad_norm, learning_rate))
        return step < 2

    result = magicvo.train(TINY, data=dataset, out=tmp_path / "run", max_steps=5, on_step=on_step)
    assert [s[0] for s in seen] == [1, 2]
    assert all(np.isfinite(s[1]) and s[1] > 0 and s[2] > 0 and s[3] > 0 for s in seen)
    assert result["stopped_by_caller"] and result["interrupted"] and result["steps"] == 2
    # The log's step, loss, gradient norm and learning rate (6 digits) are the callback's, and the
    # run resumes from the checkpoint it left.
    log = (tmp_path / "run" / "train_log.csv").read_text().splitlines()
    header = log[0].split(",")
    for line, (step, loss, grad_norm, learning_rate) in zip(log[1:], seen, strict=True):
        row = dict(zip(header, map(float, line.split(","))))
        assert row["step"] == step
        assert (row["loss"], row["grad_norm"], row["learning_rate"]) == pytest.approx((loss, grad_norm, learning_rate),
                                                                                    rel=5e-6)
    again = magicvo.train(TINY, data=dataset, out=tmp_path / "more", resume=result["last_checkpoint"], max_steps=1)
    assert again["steps"] == 3


def test_an_exception_in_on_step_stops_the_run_and_is_raised(dataset, tmp_path):
    def on_step(step, *_):
        raise KeyError("from the callback")

    with pytest.raises(KeyError, match="from the callback"):
        magicvo.train(TINY, data=dataset, out=tmp_path / "run", max_steps=5, on_step=on_step)
    assert (tmp_path / "run" / "last.h5").exists()  # the step's checkpoint was written first


def test_ctrl_c_stops_after_the_step_with_a_checkpoint(dataset, tmp_path):
    def on_step(step, *_):
        if step == 1:
            os.kill(os.getpid(), signal.SIGINT)  # as a terminal's Ctrl-C or a notebook's interrupt

    result = magicvo.train(TINY, data=dataset, out=tmp_path / "run", max_steps=5, on_step=on_step)
    assert result["signalled"] and result["interrupted"] and result["steps"] == 1
    assert (tmp_path / "run" / "last.h5").exists()
    # Python's handler is back: a Ctrl-C now is a KeyboardInterrupt.
    with pytest.raises(KeyboardInterrupt):
        os.kill(os.getpid(), signal.SIGINT)
        time.sleep(1)
