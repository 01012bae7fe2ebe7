#!/usr/bin/python3
"""A MagicVO-CL checkpoint as PyTorch: `export_torch.py CKPT.h5 OUT.pt [--onnx OUT.onnx --window T]`.

OUT.pt holds {"config": the checkpoint's configuration, "state_dict": ...} for DeployedMagicVO in
scripts/torch_magicvo.py: the parameters under their own names (conv1.0.weight, lstm.weight_ih_l0,
fc.0.weight, ...), and as buffers the input normalisation (input_mean, input_std) and the output
standardisation (pose_mean, pose_std). Load it with

    import torch, torch_magicvo
    saved = torch.load("OUT.pt")
    model = torch_magicvo.DeployedMagicVO(torch_magicvo.arguments_from_config(saved["config"]))
    model.load_state_dict(saved["state_dict"])
    model.eval()   # frames (B, T+1, 3, H, W), RGB in [0, 1], at the model's size -> poses (B, T, 6)

--onnx also writes that graph for a fixed window of T pairs (torch.onnx.export, opset 14): input
"frames" (1, T+1, 3, H, W) in [0, 1], output "poses" (1, T, 6), normalisation and pose
de-standardisation inside. Needs Debian's python3-torch, python3-h5py and python3-yaml.
"""
import argparse
import os
import sys

import h5py
import torch
import yaml

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import torch_magicvo  # noqa: E402
from checked_output import check_finite, fail, output_file  # noqa: E402


def load_checkpoint(path):
    """The checkpoint's model as a DeployedMagicVO (float32, evaluation mode), and its configuration."""
    with h5py.File(path, "r") as f:
        if "config" not in f or "model" not in f:
            sys.exit(f"{path}: not a MagicVO-CL checkpoint (no /config or /model)")
        text = f["config"][()]
        config = yaml.safe_load(text.decode() if isinstance(text, bytes) else text)
        model = torch_magicvo.DeployedMagicVO(torch_magicvo.arguments_from_config(config))
        state = model.state_dict()
        problems = []
        for name, value in list(state.items()):
            if name in ("input_mean", "input_std", "pose_mean", "pose_std") or name.endswith("num_batches_tracked"):
                continue  # the model's constants, below; the count matters only for momentum=None
            if name not in f["model"]:
                problems.append(f"missing: /model/{name} {tuple(value.shape)}")
            elif tuple(f["model"][name].shape) != tuple(value.shape):
                problems.append(f"wrong shape: /model/{name} is {f['model'][name].shape}, PyTorch's {tuple(value.shape)}")
            else:
                state[name] = torch.from_numpy(f["model"][name][()]).to(value.dtype)
        extra = sorted(set(f["model"]) - set(state))
        problems += [f"not in the PyTorch model: /model/{name}" for name in extra]
        if problems:
            sys.exit(f"{path}: the parameters do not match scripts/torch_magicvo.py:\n  " + "\n  ".join(problems))
        # The model's constants: in /model since format 2, beside it in /normalization in format 1
        # (whose first files have no pose_mean and pose_std: the identity).
        format1 = {"input_mean": "normalization/mean", "input_std": "normalization/std",
                   "pose_mean": "normalization/pose_mean", "pose_std": "normalization/pose_std"}
        for name, old in format1.items():
            where = f"model/{name}" if f"model/{name}" in f else old
            if where in f:
                state[name] = torch.tensor(f[where][()], dtype=torch.float32)
    model.load_state_dict(state)
    model.eval()
    return model, config


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("checkpoint")
    p.add_argument("out", help="the .pt file to write")
    p.add_argument("--onnx", help="also write the ONNX graph here")
    p.add_argument("--window", type=int, default=0, help="ONNX: pairs per window (default: the checkpoint's data.steps)")
    a = p.parse_args()
    model, config = load_checkpoint(a.checkpoint)
    for name, value in model.state_dict().items():
        check_finite(name, value, a.checkpoint)
    with output_file(a.out) as temporary:
        torch.save({"config": config, "state_dict": model.state_dict()}, temporary)
    count = sum(v.numel() for v in model.parameters())
    print(f"{a.out}: {count} parameters and the normalisation of {a.checkpoint}")
    if a.onnx:
        steps = a.window or int(config["data"]["steps"])
        m = config["model"]
        frames = torch.rand(1, steps + 1, 3, int(m["input_height"]), int(m["input_width"]))
        with output_file(a.onnx) as temporary:
            torch.onnx.export(model, (frames,), temporary, input_names=["frames"], output_names=["poses"],
                              opset_version=14)
        print(f"{a.onnx}: frames (1, {steps + 1}, 3, {m['input_height']}, {m['input_width']}) in [0, 1] -> poses (1, {steps}, 6)")


if __name__ == "__main__":
    main()
