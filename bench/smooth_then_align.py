"""Alignment trials that smooth first: the smoothing action field for the first N actions, then the alignment model.

    python bench/smooth_then_align.py --smooth 10 --scenes 30 --workers 2 --out results/evaluations/align_smooth10
    robot-app compare results/evaluations/align_smooth10:smooth_then_align results/evaluations/align_hab_rgb:action_field

The alignment model plateaus on piles it has not unfolded (final coverage 0.67 where the smoothing model reaches
0.70 in 10 actions): this hands the first ``--smooth`` actions to the shipped smoothing model, which was trained on
four times the data, and the rest of the 36 to the shipped alignment model (a staged policy of Dec 21 that did
this by a stop rule ended behind: docs/alignment.md, "Smoothing first"). Scenes, stop rule and rows are
``robot-app eval --task align``'s, so the folder pairs with its folders (an experiment, not a policy of the product).
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import time
from pathlib import Path

import numpy as np

from policies.base import PolicyDecision

NAME = "smooth_then_align"


class SmoothThenAlign:
    """The smoothing policy for the first ``smooth_actions`` decisions of a trial, then the alignment policy."""

    name = NAME

    def __init__(self, smoothing, alignment, smooth_actions: int) -> None:
        self.smoothing, self.alignment, self.smooth_actions = smoothing, alignment, smooth_actions
        self.decisions = 0

    def set_target(self, target_mask: np.ndarray) -> None:
        self.alignment.set_target(target_mask)
        self.decisions = 0

    def set_table(self, T_base_camera: np.ndarray, plane) -> None:
        for policy in (self.smoothing, self.alignment):
            if hasattr(policy, "set_table"):
                policy.set_table(T_base_camera, plane)

    def act(self, frame, mask: np.ndarray, k: int = 5) -> PolicyDecision:
        t0 = time.perf_counter()
        self.decisions += 1
        policy = self.smoothing if self.decisions <= self.smooth_actions else self.alignment
        decision = policy.act(frame, mask, k)
        return PolicyDecision(decision.action, decision.candidates, decision.field, time.perf_counter() - t0)


_POLICY: SmoothThenAlign | None = None


def _init(smooth_actions: int) -> None:
    import os

    import torch

    from policies.registry import make_policy

    global _POLICY
    os.environ["OMP_NUM_THREADS"] = "1"
    torch.set_num_threads(1)
    _POLICY = SmoothThenAlign(make_policy("action_field"), make_policy("action_field", task="align"), smooth_actions)


def run_seed(seed: int, out: Path) -> dict:
    from robot_app.sim_setup import make_sim_cell
    from robot_app.trial_setup import SimTrialSetup, runner_on_cell
    from trials.runner import TrialConfig
    from trials.stopping import StopRule

    cell = make_sim_cell("long_sleeve", None, "hard", seed, 400)
    setup = SimTrialSetup(garment="long_sleeve", difficulty="hard", seed=seed, vertices=400, task="align")
    stop = StopRule.for_alignment(36, 0.01, 10)
    row = {"policy": NAME, "category": "long_sleeve", "difficulty": "hard", "seed": seed}
    runner = runner_on_cell(cell, setup, _POLICY, out / "trials" / f"long_sleeve_hard_{seed}_{NAME}",
                            TrialConfig(stop=stop, rerun=False, repeat_radius_px=32.0, repeat_min_gain=0.01),
                            echo=lambda _: None)
    result = runner.run()
    return {**row, "coverages": result.coverages, "actions": result.actions, "stop_reason": result.stop_reason,
            "ious": result.ious}


def main() -> None:
    from mock_hardware.physics import PHYSICS_VERSION

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--smooth", type=int, default=10, help="actions of the smoothing model before alignment's")
    parser.add_argument("--scenes", type=int, default=30)
    parser.add_argument("--first-seed", type=int, default=1_000_000)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--out", type=Path, default=Path("results/evaluations/align_smooth10"))
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    results = args.out / "results.jsonl"
    done = {json.loads(line)["seed"] for line in results.read_text().splitlines()} if results.exists() else set()
    seeds = [s for s in range(args.first_seed, args.first_seed + args.scenes) if s not in done]
    settings = {"task": "align", "physics_version": PHYSICS_VERSION, "policies": [NAME], "smooth": args.smooth}
    config = args.out / "config.json"
    if done and json.loads(config.read_text()) != settings:
        raise SystemExit(f"{args.out} holds trials made with other settings ({config}); choose another --out")
    config.write_text(json.dumps(settings, indent=2))
    with mp.get_context("spawn").Pool(args.workers, initializer=_init, initargs=(args.smooth,)) as pool:
        for row in pool.imap_unordered(_run, [(s, args.out) for s in seeds]):
            with results.open("a") as fh:
                fh.write(json.dumps(row) + "\n")
            print(f"seed {row['seed']}: IoU {row['ious'][0]:.3f} -> {row['ious'][-1]:.3f} in {row['actions']} actions",
                  flush=True)


def _run(job: tuple[int, Path]) -> dict:
    return run_seed(*job)


if __name__ == "__main__":
    main()
