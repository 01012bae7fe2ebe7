#!/usr/bin/env python3
"""docs/python.md's worked example: load the main job's checkpoint, predict a held-out sequence
without its ground truth, plot the trajectory beside the ground truth, score it with the KITTI
metrics, and fine-tune the model for a few steps.

    python examples/python/predict_and_score.py --checkpoint runs/demo/best.h5 --data data/demo

The figures it prints for each sequence are those of `magicvo eval` of the same checkpoint
(runs/demo/eval/results.json after scripts/demo.sh).
"""
import argparse
from pathlib import Path

import magicvo


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", default="runs/demo/best.h5")
    parser.add_argument("--data", default="data/demo", help="a dataset in the KITTI layout")
    parser.add_argument("--sequences", default="04,05")
    parser.add_argument("--out", default="runs/python-example", help="plots and the fine-tuned run")
    parser.add_argument("--fine-tune-steps", type=int, default=5)
    parser.add_argument("--device", default=None)
    args = parser.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)

    model = magicvo.load(args.checkpoint, device=args.device)
    print(f"{args.checkpoint} on {model.device}: input {model.input_size[0]}x{model.input_size[1]}, "
          f"{model.default_window} pairs per pass")
    for sequence in args.sequences.split(","):
        frames = Path(args.data) / "sequences" / sequence / "image_2"
        trajectory = model.predict(frames)  # no ground truth needed
        trajectory.to_kitti(out / f"{sequence}.txt")
        truth = magicvo.read_poses(Path(args.data) / "poses" / f"{sequence}.txt")
        errors = magicvo.metrics(truth, trajectory.poses)
        print(f"{sequence}: t_rel {errors['t_rel_percent']:.2f} %, r_rel {errors['r_rel_deg_per_100m']:.2f} deg/100 m, "
              f"{errors['segments']} segments, {len(trajectory.poses)} poses")
        plot(truth, trajectory.poses, out / f"{sequence}_trajectory.png", f"{sequence}: {args.checkpoint}")

    if args.fine_tune_steps:
        def on_step(step, loss, grad_norm, learning_rate):
            print(f"  step {step}: loss {loss:.4f}, gradient norm {grad_norm:.3f}, learning rate {learning_rate:.2e}")
        result = magicvo.train(model.config, data=args.data, out=out / "fine-tune", resume=args.checkpoint,
                               max_steps=args.fine_tune_steps, on_step=on_step, overwrite=True)
        print(f"fine-tuned to step {result['steps']}: {result['last_checkpoint']}")


def plot(truth, estimate, path, title):
    """x-z (the ground plane), equal axes, as `magicvo eval` draws it; without matplotlib, nothing."""
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        print(f"  (no matplotlib: pip install matplotlib to draw {path})")
        return
    figure, axes = plt.subplots(figsize=(6, 6))
    axes.plot(truth[:, 0, 3], truth[:, 2, 3], label="ground truth")
    axes.plot(estimate[:, 0, 3], estimate[:, 2, 3], label="predicted")
    axes.plot(truth[0, 0, 3], truth[0, 2, 3], "ko", label="start")
    axes.set_aspect("equal")
    axes.set_xlabel("x (m)")
    axes.set_ylabel("z (m)")
    axes.set_title(title)
    axes.legend()
    figure.savefig(path, dpi=100)
    plt.close(figure)
    print(f"  plot: {path}")


if __name__ == "__main__":
    main()
