"""Model.predict and Trajectory against `magicvo predict` for the same checkpoint and frames: the
written trajectories are the same text, digit for digit."""
import os
import threading

import numpy as np
import pytest

import magicvo
from conftest import cli


def write_ppm(path, frame):
    """A binary PPM (P6): the array's bytes exactly, which OpenCV reads back unchanged."""
    height, width, _ = frame.shape
    with open(path, "wb") as f:
        f.write(f"P6 {width} {height} 255\n".encode() + np.ascontiguousarray(frame).tobytes())


def frames_array(count=9, height=90, width=150, seed=5):
    """Smooth random frames (a noise image shifted a pixel a frame): not the model's input size,
    so they are resized as footage is."""
    rng = np.random.default_rng(seed)
    base = rng.integers(0, 256, size=(height, width + count, 3), dtype=np.uint8)
    return np.stack([base[:, i:i + width] for i in range(count)])


def test_predict_of_images_is_the_commands(checkpoint, dataset, tmp_path):
    images = dataset / "sequences" / "02" / "image_2"
    cli("predict", "--checkpoint", checkpoint, "--images", images, "--out", tmp_path / "cli.txt")
    model = magicvo.load(checkpoint)
    files = sorted(str(p) for p in images.iterdir())
    for name, frames in [("list", files), ("folder", images)]:
        trajectory = model.predict(frames)
        trajectory.to_kitti(tmp_path / f"{name}.txt")
        assert (tmp_path / f"{name}.txt").read_text() == (tmp_path / "cli.txt").read_text(), name
        assert trajectory.relative.shape == (len(files) - 1, 6)
        assert trajectory.poses.shape == (len(files), 3, 4)
    # The poses are the file's numbers (which print them to 10 digits), from the identity.
    np.testing.assert_allclose(trajectory.poses, magicvo.read_poses(tmp_path / "cli.txt"), rtol=1e-9, atol=1e-12)
    np.testing.assert_array_equal(trajectory.poses[0], np.eye(3, 4))


@pytest.mark.parametrize("window", [None, 0, 2])
def test_predict_of_an_array_is_the_commands_of_the_same_frames(checkpoint, tmp_path, window):
    frames = frames_array()
    folder = tmp_path / "frames"
    folder.mkdir()
    for i, frame in enumerate(frames):
        write_ppm(folder / f"{i:06d}.ppm", frame)
    args = [] if window is None else ["--window", window]
    cli("predict", "--checkpoint", checkpoint, "--images", folder, "--out", tmp_path / "cli.txt", *args)
    trajectory = magicvo.load(checkpoint).predict(frames, window=window)
    trajectory.to_kitti(tmp_path / "python.txt")
    assert (tmp_path / "python.txt").read_text() == (tmp_path / "cli.txt").read_text()
    assert trajectory.times is None  # frames in memory have no times


def test_a_strided_array_gives_what_its_copy_gives(checkpoint):
    frames = frames_array()
    model = magicvo.load(checkpoint)
    reversed_channels = frames[..., ::-1]  # a view: not C-contiguous
    a = model.predict(reversed_channels).relative
    b = model.predict(np.ascontiguousarray(reversed_channels)).relative
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, model.predict(frames).relative)  # the channels are read as RGB


def test_tum_output_is_the_commands(checkpoint, dataset, tmp_path):
    images = dataset / "sequences" / "02" / "image_2"
    times = dataset / "sequences" / "02" / "times.txt"
    cli("predict", "--checkpoint", checkpoint, "--images", images, "--out", tmp_path / "cli.txt", "--format", "tum",
        "--times", times)
    stamps = [float(line) for line in times.read_text().split()]
    magicvo.load(checkpoint).predict(images).to_tum(tmp_path / "python.txt", stamps)
    assert (tmp_path / "python.txt").read_text() == (tmp_path / "cli.txt").read_text()
    with pytest.raises(magicvo.DataError, match="no times"):
        magicvo.load(checkpoint).predict(frames_array()).to_tum(tmp_path / "none.txt")


def test_state_dict_is_the_checkpoints_under_pytorchs_names(checkpoint):
    h5py = pytest.importorskip("h5py") if not os.environ.get("MAGICVO_REQUIRE_FULL") else __import__("h5py")
    state = magicvo.load(checkpoint).state_dict()
    with h5py.File(checkpoint, "r") as f:
        assert sorted(state) == sorted(f["model"])
        for name, value in state.items():
            stored = f["model"][name][()]
            assert value.shape == stored.shape, name
            assert value.dtype == stored.dtype, name
            np.testing.assert_array_equal(value, stored, err_msg=name)
    assert "conv1.0.weight" in state and "lstm.weight_ih_l0" in state and "input_mean" in state


def test_config_is_every_key_of_the_checkpoints(checkpoint):
    config = magicvo.load(checkpoint).config
    assert config["model"]["lstm_hidden"] == 16 and config["model"]["input_width"] == 128
    assert config["optimizer"]["type"] == "adagrad" and config["optimizer"]["learning_rate"] == 0.01
    assert config["data"]["cache_frames"] is True
    assert config["train"]["max_steps"] == 3  # the command line's override, as the run had it


def test_predict_releases_the_gil(checkpoint):
    """Python runs in another thread while predict works. With the GIL held through the call the
    counting thread would stand still from the call to its return, but for one switch interval
    (5 ms) at its start; released, it counts at its own rate all through."""
    import time

    model = magicvo.load(checkpoint)
    frames = frames_array(count=120)
    done = threading.Event()
    counter = [0]

    def count():
        while not done.is_set():
            counter[0] += 1

    thread = threading.Thread(target=count)
    thread.start()
    try:
        start, c0 = time.perf_counter(), counter[0]
        time.sleep(0.2)  # the counter alone: its rate
        rate = (counter[0] - c0) / (time.perf_counter() - start)
        start, c0 = time.perf_counter(), counter[0]
        trajectory = model.predict(frames)
        seconds, during = time.perf_counter() - start, counter[0] - c0
    finally:
        done.set()
        thread.join()
    assert trajectory.relative.shape == (119, 6)
    assert seconds > 0.05, "the predict is too short to tell"
    # Held, `during` would be at most a switch interval's count (rate * 0.005, under 10 % of this
    # bound). Released, the counter shares the CPU with predict's threads, so not its whole rate.
    assert during > 0.1 * rate * seconds, (during, rate, seconds)


def test_two_threads_predict_with_two_models_as_they_do_alone(checkpoint):
    """Each model has its own context and queue: two threads at once give what each gives alone."""
    frames = [frames_array(seed=11), frames_array(seed=12)]
    models = [magicvo.load(checkpoint), magicvo.load(checkpoint)]
    alone = [m.predict(f).relative for m, f in zip(models, frames)]
    together = [None, None]

    def work(i):
        together[i] = models[i].predict(frames[i]).relative

    threads = [threading.Thread(target=work, args=(i,)) for i in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    for a, b in zip(alone, together):
        np.testing.assert_array_equal(a, b)


def write_raw_avi(path, frames, fps=10):
    """An uncompressed AVI (24-bit DIB frames, bottom-up BGR): lossless, readable by OpenCV's
    FFmpeg backend, and written here without any video library. Rows must be a multiple of 4 bytes."""
    import struct

    count, height, width, _ = frames.shape
    assert (width * 3) % 4 == 0
    size = width * height * 3

    def chunk(fourcc, data):
        return fourcc + struct.pack("<I", len(data)) + data + (b"\0" if len(data) % 2 else b"")

    def riff_list(kind, fourcc, data):
        return kind + struct.pack("<I", len(data) + 4) + fourcc + data

    avih = struct.pack("<14I", 1000000 // fps, size * fps, 0, 0x10, count, 0, 1, size, width, height, 0, 0, 0, 0)
    # flags, priority, language, initial frames, scale, rate, start, length, buffer size, quality,
    # sample size, the frame's rectangle
    strh = b"vids" + b"DIB " + struct.pack("<IHH6IiI4h", 0, 0, 0, 0, 1, fps, 0, count, size, -1, 0, 0, 0, width,
                                           height)
    strf = struct.pack("<IiiHHIIiiII", 40, width, height, 1, 24, 0, size, 0, 0, 0, 0)
    hdrl = riff_list(b"LIST", b"hdrl", chunk(b"avih", avih) + riff_list(b"LIST", b"strl", chunk(b"strh", strh) +
                                                                       chunk(b"strf", strf)))
    movi, index, offset = b"", b"", 4
    for frame in frames:
        data = np.ascontiguousarray(frame[::-1, :, ::-1]).tobytes()  # bottom-up, BGR
        movi += chunk(b"00db", data)
        index += b"00db" + struct.pack("<III", 0x10, offset, len(data))
        offset += 8 + len(data)
    body = hdrl + riff_list(b"LIST", b"movi", movi) + chunk(b"idx1", index)
    with open(path, "wb") as f:
        f.write(riff_list(b"RIFF", b"AVI ", body))


def test_predict_of_a_video_is_the_commands_and_its_frames(checkpoint, tmp_path):
    frames = frames_array(count=12, height=72, width=160)
    write_raw_avi(tmp_path / "drive.avi", frames)
    cli("predict", "--checkpoint", checkpoint, "--video", tmp_path / "drive.avi", "--out", tmp_path / "cli.txt")
    model = magicvo.load(checkpoint)
    trajectory = model.predict(tmp_path / "drive.avi")
    trajectory.to_kitti(tmp_path / "python.txt")
    assert (tmp_path / "python.txt").read_text() == (tmp_path / "cli.txt").read_text()
    np.testing.assert_allclose(trajectory.times, np.arange(12) / 10, atol=1e-9)  # the container's 10 fps
    # The video is lossless: its frames give what the same frames in memory give.
    np.testing.assert_array_equal(trajectory.relative, model.predict(frames).relative)
    assert len(model.predict(tmp_path / "drive.avi", fps=5).poses) == 6  # every other frame
