"""A picture of one simulated trial: the camera frame before each pull with the pull drawn, and the coverage curve.

    python bench/trial_figure.py --garment long_sleeve --seed 1000001 --policy action_field --out results/trial.png
    python bench/trial_figure.py --task align --seed 1000010 --panels 6 --every 6 --out results/trial_align.png

With ``--task align`` the target's outline is drawn over each frame and the curve is the IoU with it.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")

from robot_app.trial_setup import SimTrialSetup, make_policy, sim_trial_runner
from trials.record import read_record
from trials.runner import TrialConfig
from trials.stopping import StopRule


class _KeepFrames:
    """The runner's camera, keeping every frame it hands out."""

    def __init__(self, camera) -> None:
        self._camera, self.frames = camera, []

    def __getattr__(self, name):
        return getattr(self._camera, name)

    def capture(self):
        frame = self._camera.capture()
        self.frames.append(frame.rgb.copy())
        return frame


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--garment", default="long_sleeve")
    parser.add_argument("--seed", type=int, default=1_000_001)
    parser.add_argument("--policy", default="action_field")
    parser.add_argument("--checkpoint", type=Path, help="the policy's checkpoint, if not the shipped one")
    parser.add_argument("--task", choices=["smooth", "align"], default="smooth")
    parser.add_argument("--panels", type=int, default=4, help="frames shown")
    parser.add_argument("--every", type=int, default=1, help="actions between the frames shown (1: the first ones)")
    parser.add_argument("--out", type=Path, default=Path("results/trial.png"))
    args = parser.parse_args()
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folder = Path("runs") / f"figure_{args.task}_{args.garment}_{args.seed}_{args.policy}"
    setup = SimTrialSetup(garment=args.garment, seed=args.seed, task=args.task)
    policy = make_policy(args.policy, args.seed, args.checkpoint, task=args.task)
    stop = StopRule.for_task(args.task)
    runner = sim_trial_runner(setup, policy, folder, TrialConfig(rerun=False, stop=stop), echo=print)
    runner.camera = camera = _KeepFrames(runner.camera)
    runner.run()
    record = read_record(folder)
    steps = record.steps
    shown = list(range(0, len(steps) - 1, max(args.every, 1)))[: args.panels]
    measure = "iou" if args.task == "align" else "coverage"
    n = len(shown)
    fig, axes = plt.subplots(1, n + 1, figsize=(3.2 * (n + 1), 3.0), squeeze=False)
    axes = axes[0]  # a row of axes, also for a trial that made no action
    for ax, i in zip(axes, shown):
        ax.imshow(camera.frames[i])
        if runner.target_mask is not None:
            ax.contour(runner.target_mask, levels=[0.5], colors="yellow", linewidths=1)
        action = steps[i + 1].get("action")
        if action:
            dx = action["distance_px"] * np.cos(action["theta_rad"])
            dy = action["distance_px"] * np.sin(action["theta_rad"])
            ax.arrow(action["x_px"], action["y_px"], dx, dy, color="red", width=4, length_includes_head=True)
        ax.set_title(f"step {i}: {measure} {steps[i][measure]:.2f}", fontsize=9)
        ax.axis("off")
    curve = [s[measure] for s in steps]
    axes[-1].plot(range(len(curve)), curve, marker="o")
    axes[-1].set_xlabel("actions")
    axes[-1].set_ylabel(measure)
    axes[-1].set_ylim(0, 1)
    axes[-1].set_title(f"{args.policy}: {record.stop_reason[:30]}", fontsize=9)
    fig.tight_layout()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=80)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
