#!/usr/bin/python3
"""Converts a FlowNetPytorch checkpoint into the HDF5 file `magicvo train --pretrained` reads.

FlowNetPytorch (ClementPinard/FlowNetPytorch) saves `flownets_EPE1.951.pth` or `.pth.tar`: a dict
whose 'state_dict' maps names such as conv1.0.weight to tensors (or the state_dict itself). The
encoder's layers are conv1, conv2, conv3, conv3_1, conv4, conv4_1, conv5, conv5_1, conv6, conv6_1.
Without batch norm each is Sequential(Conv2d(bias=True), LeakyReLU): conv1.0.weight, conv1.0.bias.
With batch norm (FlowNetSBN) it is Sequential(Conv2d(bias=False), BatchNorm2d, LeakyReLU): the
batch norm is folded into the convolution for inference statistics,
    w' = w * gamma / sqrt(var + eps),  b' = beta - gamma * mean / sqrt(var + eps),
and written as conv*.0.weight / conv*.0.bias, for the plain encoder. With --keep-batch-norm the
batch norm is kept as it is (conv*.0.weight, conv*.1.weight, .bias, .running_mean, .running_var),
for an encoder with batch norm (model.encoder_batch_norm: true, DeepVO's). The decoder's keys are
left out.

usage: convert_flownet.py INPUT.pth[.tar] OUTPUT.h5 [--eps 1e-5 | --keep-batch-norm]
"""
import argparse
import os
import sys

import h5py
import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from checked_output import check_finite, fail, output_file, positive_number  # noqa: E402

ENCODER = ["conv1", "conv2", "conv3", "conv3_1", "conv4", "conv4_1", "conv5", "conv5_1", "conv6", "conv6_1"]


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("input")
    p.add_argument("output")
    p.add_argument("--eps", type=positive_number, default=1e-5, help="BatchNorm2d's eps (PyTorch's default), for folding")
    p.add_argument("--keep-batch-norm", action="store_true",
                   help="keep the batch norm (for model.encoder_batch_norm: true) instead of folding it")
    a = p.parse_args()
    try:
        checkpoint = torch.load(a.input, map_location="cpu")
    except (OSError, RuntimeError, EOFError) as error:
        fail(f"{a.input}: cannot read it as a PyTorch checkpoint ({error})")
    state = checkpoint.get("state_dict", checkpoint) if isinstance(checkpoint, dict) else None
    if not isinstance(state, dict):
        sys.exit(f"{a.input}: not a FlowNetPytorch checkpoint (no state_dict)")
    state = {k[len("module."):] if k.startswith("module.") else k: v for k, v in state.items()}
    for name, value in state.items():
        if any(name.startswith(layer + ".") for layer in ENCODER) and hasattr(value, "dtype"):
            check_finite(name, value, a.input)
            if name.endswith("running_var") and bool((value < 0).any()):
                fail(f"{a.input}: {name} holds a negative variance; nothing written")
    written = []
    with output_file(a.output) as temporary, h5py.File(temporary, "w") as out:
        for layer in ENCODER:
            weight = state.get(f"{layer}.0.weight")
            if weight is None:
                if layer == "conv6_1":
                    continue  # optional in MagicVO-CL's encoder
                sys.exit(f"{a.input}: missing {layer}.0.weight (keys: {', '.join(sorted(state)[:12])} ...)")
            weight = weight.double()
            has_norm = f"{layer}.1.running_mean" in state
            if a.keep_batch_norm:
                if not has_norm:
                    sys.exit(f"{a.input}: --keep-batch-norm, but {layer} has no batch norm ({layer}.1.running_mean)")
                out[f"{layer}.0.weight"] = weight.float().numpy()
                for key in ("weight", "bias", "running_mean", "running_var"):
                    out[f"{layer}.1.{key}"] = state[f"{layer}.1.{key}"].float().numpy()
                written.append(layer)
                continue
            if has_norm:  # batch norm after a bias-free convolution
                gamma, beta = state[f"{layer}.1.weight"].double(), state[f"{layer}.1.bias"].double()
                mean, var = state[f"{layer}.1.running_mean"].double(), state[f"{layer}.1.running_var"].double()
                scale = gamma / torch.sqrt(var + a.eps)
                bias = state.get(f"{layer}.0.bias", torch.zeros_like(mean)).double()
                weight = weight * scale.reshape(-1, 1, 1, 1)
                bias = beta + (bias - mean) * scale
            else:
                bias = state.get(f"{layer}.0.bias")
                if bias is None:
                    sys.exit(f"{a.input}: {layer}.0.bias is missing and there is no batch norm to fold")
                bias = bias.double()
            out[f"{layer}.0.weight"] = weight.float().numpy()
            out[f"{layer}.0.bias"] = bias.float().numpy()
            written.append(layer)
    print(f"wrote {a.output}: {', '.join(written)}")


if __name__ == "__main__":
    main()
