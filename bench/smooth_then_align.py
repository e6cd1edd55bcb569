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
from pathlib import Path

from bench.align_trials import HandOver, alignment_trial_row, run_in_pool, seeds_to_run

NAME = "smooth_then_align"


class SmoothThenAlign(HandOver):
    """The smoothing policy for the first ``smooth_actions`` decisions of a trial, then the alignment policy (only
    it is told the target)."""

    def __init__(self, smoothing, alignment, smooth_actions: int) -> None:
        super().__init__(smoothing, alignment, smooth_actions, NAME, first_aligns=False)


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

    return alignment_trial_row(make_sim_cell("long_sleeve", None, "hard", seed, 400), seed, _POLICY, NAME, out)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--smooth", type=int, default=10, help="actions of the smoothing model before alignment's")
    parser.add_argument("--scenes", type=int, default=30)
    parser.add_argument("--first-seed", type=int, default=1_000_000)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--out", type=Path, default=Path("results/evaluations/align_smooth10"))
    args = parser.parse_args()
    seeds = seeds_to_run(args.out, args.first_seed, args.scenes, {"policies": [NAME], "smooth": args.smooth})
    run_in_pool(args.out, [(s, args.out) for s in seeds], _run, args.workers, _init, (args.smooth,))


def _run(job: tuple[int, Path]) -> dict:
    return run_seed(*job)


if __name__ == "__main__":
    main()
