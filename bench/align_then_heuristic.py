"""Alignment trials that hand over: the alignment model for the first N actions, then the alignment heuristic.

    python bench/align_then_heuristic.py --model-actions 5 --scenes 30 --workers 2 --out results/evaluations/align_then_heuristic5
    robot-app compare results/evaluations/align_then_heuristic5:align_then_heuristic results/evaluations/align_hab_rgb:action_field

At the alignment stores' states, pulls proposed by both (``python bench/proposer_picks.py --label iou_delta``), the
model's pick gains more IoU than the heuristic's over the first three actions and less after them: from the
tenth action on it loses 0.010-0.031 IoU a pull more than the heuristic's. This runs that hand-over in trials. The
model runs on OpenVINO, as in the folder it pairs with; scenes, stop rule and rows are ``robot-app eval --task
align``'s (an experiment, not a policy of the product).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from bench.align_trials import HandOver, alignment_trial_row, run_in_pool, seeds_to_run

NAME = "align_then_heuristic"


_POLICY: HandOver | None = None


def _init(first_actions: int) -> None:
    import os

    import torch

    from policies.registry import make_policy

    global _POLICY
    os.environ["OMP_NUM_THREADS"] = "1"
    torch.set_num_threads(1)
    _POLICY = HandOver(make_policy("action_field", task="align", backend="openvino"),
                       make_policy("heuristic", task="align"), first_actions, NAME)


def _run(job: tuple[int, Path]) -> dict:
    from robot_app.sim_setup import make_sim_cell

    seed, out = job
    return alignment_trial_row(make_sim_cell("long_sleeve", None, "hard", seed, 400), seed, _POLICY, NAME, out)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model-actions", type=int, default=5, help="the alignment model's actions before the heuristic's")
    parser.add_argument("--scenes", type=int, default=30)
    parser.add_argument("--first-seed", type=int, default=1_000_000)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()
    if not 0 <= args.model_actions < 36:
        parser.error(f"--model-actions {args.model_actions}: give 0-35 (36 actions a trial)")
    seeds = seeds_to_run(args.out, args.first_seed, args.scenes, {"policies": [NAME], "model_actions": args.model_actions})
    if not seeds:
        print(f"{args.out}: all {args.scenes} scenes are done")
        return
    run_in_pool(args.out, [(s, args.out) for s in seeds], _run, args.workers, _init, (args.model_actions,))


if __name__ == "__main__":
    main()
