#!/usr/bin/python3
"""MagicVO in PyTorch, the same architecture and parameter names as MagicVO-CL.

Used three ways:
  parity: writes an HDF5 file with a randomly initialised model's weights, an input window, targets,
          outputs, the loss, every parameter's gradient and the parameters after one Adagrad step
          with gradient clipping, for tests/test_parity.cpp to replay on an OpenCL device;
  bench:  times the same training step and prints seconds per step and per frame pair, for
          `magicvo bench step` to print beside its own figure;
  bench-predict: times the eval-mode forward of a batch of windows (no gradients), for
          `magicvo bench predict`.

All read the model and the step from a MagicVO-CL configuration file (PyYAML). Needs Debian's
python3-torch and python3-yaml (and python3-h5py for parity). Run with --help for the options.
"""
import argparse
import sys
import time

import torch
import torch.nn as nn


class LeakyReLU(nn.LeakyReLU):
    """nn.LeakyReLU, whose branch per element can be given from outside (`branches`, True where the
    input counts as positive): parity's reference then takes the branches a replay took. Where an
    input lies within rounding of 0, the replay's sign is rounding's choice, and the two sides would
    differ at that kink by (1 - slope) of a gradient term, whatever the kernels' accuracy. `farthest`
    records how far from 0, relative to the layer's largest input, the given branches were taken
    against the input's own sign."""

    branches = None
    farthest = 0.0
    disagreements = 0

    def forward(self, x):
        if self.branches is None:
            return super().forward(x)
        against = self.branches != (x > 0)
        if bool(against.any()):
            self.disagreements = int(against.sum())
            self.farthest = float(x.detach().abs()[against].max() / x.detach().abs().max())
        return torch.where(self.branches, x, x * self.negative_slope)


def conv(in_channels, out_channels, kernel, stride, activation=True, batch_norm=False):
    """FlowNetPytorch's conv(): with batch norm (FlowNetS-BN, DeepVO's encoder) the convolution has no bias."""
    layers = [nn.Conv2d(in_channels, out_channels, kernel, stride, (kernel - 1) // 2, bias=not batch_norm)]
    if batch_norm:
        layers.append(nn.BatchNorm2d(out_channels))
    if activation:
        layers.append(LeakyReLU(0.1))
    return nn.Sequential(*layers)


FLOWNETS = [("conv1", 64, 7, 2), ("conv2", 128, 5, 2), ("conv3", 256, 5, 2), ("conv3_1", 256, 3, 1),
            ("conv4", 512, 3, 2), ("conv4_1", 512, 3, 1), ("conv5", 512, 3, 2), ("conv5_1", 512, 3, 1),
            ("conv6", 1024, 3, 2), ("conv6_1", 1024, 3, 1)]


class MagicVO(nn.Module):
    def __init__(self, a):
        super().__init__()
        layers = FLOWNETS if a.conv6_1 else FLOWNETS[:9]
        channels = 2 * a.frame_channels
        self.layer_names = []
        for i, (name, width, kernel, stride) in enumerate(layers):
            out = max(1, round(width * a.encoder_width))
            last = i + 1 == len(layers)
            setattr(self, name, conv(channels, out, kernel, stride, activation=not last or a.final_activation,
                                     batch_norm=a.batch_norm))
            self.layer_names.append(name)
            channels = out
        with torch.no_grad():
            probe = torch.zeros(1, 2 * a.frame_channels, a.height, a.width)
            for name in self.layer_names:
                probe = getattr(self, name)(probe)
        self.features = probe.numel()
        self.lstm = nn.LSTM(self.features, a.hidden, num_layers=a.layers, batch_first=True,
                            bidirectional=a.bidirectional, dropout=a.lstm_dropout if a.layers > 1 else 0.0)
        self.head_dropout = nn.Dropout(a.head_dropout)
        out = (2 if a.bidirectional else 1) * a.hidden
        if a.head_hidden > 0:  # MagicVO's two layers
            self.fc = nn.Sequential(nn.Linear(out, a.head_hidden), LeakyReLU(0.1), nn.Linear(a.head_hidden, 6))
        else:  # DeepVO's one
            self.fc = nn.Sequential(nn.Linear(out, 6))

    def forward(self, frames):  # (B, T+1, C, H, W) -> (B, T, 6)
        b, t1 = frames.shape[:2]
        pairs = torch.cat([frames[:, :-1], frames[:, 1:]], dim=2)
        x = pairs.reshape(b * (t1 - 1), *pairs.shape[2:])
        for name in self.layer_names:
            x = getattr(self, name)(x)
        out, _ = self.lstm(x.reshape(b, t1 - 1, -1))
        return self.fc(self.head_dropout(out))


class DeployedMagicVO(MagicVO):
    """MagicVO with what a checkpoint adds to the parameters, as buffers of the state_dict: the input
    normalisation (per channel, a checkpoint's /model/input_mean and input_std) and the output
    standardisation (pose = pose_mean + pose_std * network output, /model/pose_mean and pose_std). Its
    forward takes raw frames in [0, 1], RGB, already at the model's size."""

    def __init__(self, a):
        super().__init__(a)
        self.register_buffer("input_mean", torch.full((3,), 0.5))
        self.register_buffer("input_std", torch.full((3,), 0.25))
        self.register_buffer("pose_mean", torch.zeros(6))
        self.register_buffer("pose_std", torch.ones(6))

    def forward(self, frames):  # (B, T+1, 3, H, W) in [0, 1] -> (B, T, 6) relative poses
        x = (frames - self.input_mean.view(1, 1, 3, 1, 1)) / self.input_std.view(1, 1, 3, 1, 1)
        return super().forward(x) * self.pose_std + self.pose_mean


def arguments_from_config(config):
    """The architecture options of a MagicVO-CL configuration (a checkpoint's /config, parsed)."""
    m = config["model"]
    return argparse.Namespace(
        frame_channels=int(m["frame_channels"]), height=int(m["input_height"]), width=int(m["input_width"]),
        encoder_width=float(m["encoder_width"]), conv6_1=bool(m["encoder_conv6_1"]),
        final_activation=bool(m["encoder_final_activation"]), hidden=int(m["lstm_hidden"]), layers=int(m["lstm_layers"]),
        head_hidden=int(m["head_hidden"]), lstm_dropout=float(m["lstm_dropout"]), head_dropout=float(m["head_dropout"]),
        # absent from the configurations of checkpoints written before DeepVO
        batch_norm=bool(m.get("encoder_batch_norm", False)), bidirectional=bool(m.get("lstm_bidirectional", True)))


def windows(pairs, steps):
    """The windows `magicvo predict` runs: back to back, and one more ending at the last pair when
    the sequence does not divide; each pair is taken from the first window that holds it."""
    steps = min(steps, pairs) if steps > 0 else pairs
    starts = list(range(0, pairs - steps + 1, steps))
    if starts[-1] + steps < pairs:
        starts.append(pairs - steps)
    return starts, steps


def predict_sequence(model, frames, steps):
    """Relative poses of consecutive frames (N, 3, H, W) in [0, 1], windows as `magicvo predict`."""
    pairs = frames.shape[0] - 1
    starts, steps = windows(pairs, steps)
    out = torch.zeros(pairs, 6, dtype=frames.dtype)
    done = torch.zeros(pairs, dtype=torch.bool)
    with torch.no_grad():
        for start in starts:
            pose = model(frames[start:start + steps + 1].unsqueeze(0))[0]
            for t in range(steps):
                if not done[start + t]:
                    out[start + t], done[start + t] = pose[t], True
    return out


def pose_loss(pose, target, w):  # the paper's equation 5: mean over batch and time
    return (((pose[..., :3] - target[..., :3]) ** 2).sum(-1) + w * ((pose[..., 3:] - target[..., 3:]) ** 2).sum(-1)).mean()


def clipped(model, scope):
    return list(model.lstm.parameters()) if scope == "lstm" else list(model.parameters())


def step_from_config(config):
    """The training step's options of a MagicVO-CL configuration: the loss, the clipping, the optimizer."""
    return dict(rotation_weight=float(config["loss"]["rotation_weight"]),
                lr=float(config["optimizer"]["learning_rate"]), optimizer=str(config["optimizer"]["type"]),
                max_norm=float(config["clip"]["max_norm"]), clip_scope=str(config["clip"]["scope"]))


def arguments():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("mode", choices=["parity", "bench", "bench-predict"])
    p.add_argument("--config", required=True,
                   help="a MagicVO-CL configuration with every key written out (as `magicvo` writes it for this "
                        "script, and as a checkpoint's /config holds it): the model, the loss, the clipping and "
                        "the optimizer (parity always takes Adagrad's update)")
    p.add_argument("--out", help="parity: the HDF5 file to write")
    p.add_argument("--batch", type=int, default=1)
    p.add_argument("--steps", type=int, default=6, help="T: frame pairs per window")
    p.add_argument("--double", type=int, default=1, help="parity: compute in float64")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--repeats", type=int, default=2, help="bench: timed steps after the warm-up (the best is kept)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--branches", help="parity: an HDF5 file whose /signs (uint8, 1 for a positive output) give every "
                                      "LeakyReLU's branch, layer after layer in the model's order, as a replay took them")
    a = p.parse_args()
    import yaml
    with open(a.config) as f:
        config = yaml.safe_load(f)
    options = vars(arguments_from_config(config))
    options.update(step_from_config(config))
    for key, value in options.items():
        setattr(a, key, value)
    return a


def parity(a):
    import h5py
    if a.double:
        torch.set_default_dtype(torch.float64)
    torch.manual_seed(a.seed)
    model = MagicVO(a)
    frames = torch.randn(a.batch, a.steps + 1, a.frame_channels, a.height, a.width)
    target = torch.randn(a.batch, a.steps, 6) * 0.1
    def state(model):  # num_batches_tracked only matters for momentum=None, which MagicVO-CL does not offer
        return {name: value for name, value in model.state_dict().items() if not name.endswith("num_batches_tracked")}

    with h5py.File(a.out, "w") as f:
        for name, value in state(model).items():
            f[f"params/{name}"] = value.numpy()
        f["frames"] = frames.numpy()
        f["target"] = target.numpy()
        optimizer = torch.optim.Adagrad(model.parameters(), lr=a.lr)
        activations = [m for m in model.modules() if isinstance(m, LeakyReLU)]
        if a.branches:
            with h5py.File(a.branches, "r") as given:
                signs = torch.from_numpy(given["signs"][()].astype(bool))
            sizes = []  # each activation's shape, from a pass that changes no state (batch norms in eval)
            hooks = [m.register_forward_hook(lambda m, i, o: sizes.append(o.shape)) for m in activations]
            model.eval()
            with torch.no_grad():
                model(frames)
            for h in hooks:
                h.remove()
            if sum(s.numel() for s in sizes) != signs.numel():
                sys.exit(f"--branches {a.branches}: {signs.numel()} signs for {sum(s.numel() for s in sizes)} activations")
            first = 0
            for m, shape in zip(activations, sizes):
                m.branches = signs[first:first + shape.numel()].reshape(shape)
                first += shape.numel()
        model.train()
        optimizer.zero_grad()
        pose = model(frames)
        loss = pose_loss(pose, target, a.rotation_weight)
        loss.backward()
        f["output"] = pose.detach().numpy()
        f["loss"] = [loss.item()]
        for name, p in model.named_parameters():
            f[f"grads/{name}"] = p.grad.numpy()
        norm = torch.nn.utils.clip_grad_norm_(clipped(model, a.clip_scope), a.max_norm) if a.max_norm > 0 else 0.0
        f["grad_norm"] = [float(norm)]
        optimizer.step()
        for name, value in state(model).items():  # the batch norms' running statistics after the pass too
            f[f"params_after/{name}"] = value.numpy()
        f["branches_against"] = [float(sum(m.disagreements for m in activations))]
        f["branches_farthest"] = [max([m.farthest for m in activations], default=0.0)]
    print(f"wrote {a.out}: {sum(p.numel() for p in model.parameters())} parameters, loss {loss.item():.6g}")


def bench(a):
    torch.set_num_threads(a.threads)
    torch.manual_seed(a.seed)
    model = MagicVO(a)
    optimizers = {"adagrad": torch.optim.Adagrad, "adam": torch.optim.Adam, "sgd": torch.optim.SGD}
    optimizer = optimizers[a.optimizer](model.parameters(), lr=a.lr)
    frames = torch.randn(a.batch, a.steps + 1, a.frame_channels, a.height, a.width)
    target = torch.randn(a.batch, a.steps, 6) * 0.1

    def step():
        optimizer.zero_grad()
        loss = pose_loss(model(frames), target, a.rotation_weight)
        loss.backward()
        if a.max_norm > 0:
            torch.nn.utils.clip_grad_norm_(clipped(model, a.clip_scope), a.max_norm)
        optimizer.step()

    step()  # warm-up
    times = []
    for _ in range(a.repeats):
        start = time.perf_counter()
        step()
        times.append(time.perf_counter() - start)
    best = min(times)
    print(f"torch {torch.__version__} threads {torch.get_num_threads()} B={a.batch} T={a.steps} {a.optimizer}: "
          f"step {best:.6g} s, {best / (a.batch * a.steps):.6g} s per pair, peak resident {peak_resident_mib():.0f} MiB")


def bench_predict(a):
    """Inference as `magicvo bench predict` times it: the eval-mode forward of a batch of windows."""
    torch.set_num_threads(a.threads)
    torch.manual_seed(a.seed)
    model = MagicVO(a).eval()
    frames = torch.rand(a.batch, a.steps + 1, a.frame_channels, a.height, a.width)
    times = []
    with torch.no_grad():
        model(frames)  # warm-up
        for _ in range(a.repeats):
            start = time.perf_counter()
            model(frames)
            times.append(time.perf_counter() - start)
    best = min(times)
    print(f"torch {torch.__version__} threads {torch.get_num_threads()} eval B={a.batch} T={a.steps}: "
          f"forward {best:.6g} s, {a.batch * a.steps / best:.6g} pairs per second, "
          f"peak resident {peak_resident_mib():.0f} MiB")


def peak_resident_mib():
    """This process's own peak (VmHWM starts again at exec; getrusage's maxrss would include the
    forking parent's pages)."""
    with open("/proc/self/status") as status:
        return next(int(line.split()[1]) for line in status if line.startswith("VmHWM:")) / 1024


if __name__ == "__main__":
    args = arguments()
    {"parity": parity, "bench": bench, "bench-predict": bench_predict}[args.mode](args)
