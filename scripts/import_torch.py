#!/usr/bin/python3
"""A model trained in PyTorch, for fine-tuning in MagicVO-CL: `import_torch.py IN.pt OUT.h5`.

IN.pt is a state_dict of scripts/torch_magicvo.py's MagicVO (or DeployedMagicVO, or what
export_torch.py writes: {"state_dict": ...}). OUT.h5 holds every parameter at the top level under
its own name, as `magicvo train --pretrained OUT.h5` reads it: with the Bi-LSTM's and the head's
parameters in the file, the whole model starts from them, not only the encoder. The configuration
must describe the same architecture (a mismatch is an error naming the parameter and both shapes).
The input normalisation and pose statistics are not imported: training here computes them from its
own data. Needs Debian's python3-torch and python3-h5py.
"""
import argparse
import os
import sys

import h5py
import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from checked_output import check_finite, fail, output_file  # noqa: E402

BUFFERS = ("input_mean", "input_std", "pose_mean", "pose_std")


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("state_dict", help="a .pt file")
    p.add_argument("out", help="the HDF5 file to write")
    a = p.parse_args()
    try:
        saved = torch.load(a.state_dict, map_location="cpu")
    except (OSError, RuntimeError, EOFError) as error:
        fail(f"{a.state_dict}: cannot read it as a PyTorch file ({error})")
    state = saved["state_dict"] if isinstance(saved, dict) and "state_dict" in saved else saved
    if not isinstance(state, dict) or not state:
        sys.exit(f"{a.state_dict}: no state_dict in it")
    names = [n for n in state if n not in BUFFERS]
    for required in ("conv1.0.weight", "lstm.weight_ih_l0", "fc.0.weight"):
        if required not in names:
            sys.exit(f"{a.state_dict}: no {required}: not a state_dict of scripts/torch_magicvo.py's MagicVO")
    for name in names:
        check_finite(name, state[name], a.state_dict)
    with output_file(a.out) as temporary, h5py.File(temporary, "w") as f:
        for name in names:
            f[name] = state[name].detach().to(torch.float32).numpy()
    print(f"{a.out}: {len(names)} tensors ({sum(state[n].numel() for n in names)} parameters); "
          f"train with --pretrained {a.out}")


if __name__ == "__main__":
    main()
