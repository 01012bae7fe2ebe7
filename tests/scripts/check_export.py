#!/usr/bin/python3
"""For tests/test_export.cpp: the poses of a sequence's frames by the model that export_torch.py
wrote, in PyTorch (OUT.pt) and, when onnxruntime imports, in ONNX Runtime (OUT.onnx), windows as
`magicvo predict` runs them. Reads frames.h5 (/frames: (N, 3, H, W) in [0, 1], /window), writes
/torch and /onnx (N-1, 6) into RESULT.h5."""
import os
import sys

import h5py
import numpy as np
import torch

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..", "scripts"))
import torch_magicvo  # noqa: E402

pt, onnx_path, frames_path, result_path = sys.argv[1:5]
saved = torch.load(pt)
model = torch_magicvo.DeployedMagicVO(torch_magicvo.arguments_from_config(saved["config"]))
model.load_state_dict(saved["state_dict"])
model.eval()
with h5py.File(frames_path, "r") as f:
    frames = torch.from_numpy(f["frames"][()])
    window = int(f["window"][()][0])
with h5py.File(result_path, "w") as out:
    out["torch"] = torch_magicvo.predict_sequence(model, frames, window).numpy()
    try:
        import onnxruntime
    except ImportError:
        print("onnxruntime: not installed")
        sys.exit(0)
    session = onnxruntime.InferenceSession(onnx_path, providers=["CPUExecutionProvider"])
    starts, steps = torch_magicvo.windows(frames.shape[0] - 1, window)
    poses = np.zeros((frames.shape[0] - 1, 6), dtype=np.float32)
    done = np.zeros(frames.shape[0] - 1, dtype=bool)
    for start in starts:
        pose = session.run(["poses"], {"frames": frames[start:start + steps + 1].unsqueeze(0).numpy()})[0][0]
        for t in range(steps):
            if not done[start + t]:
                poses[start + t], done[start + t] = pose[t], True
    out["onnx"] = poses
    print(f"onnxruntime {onnxruntime.__version__}: {len(starts)} windows")
