"""Trials of the shipped action field with its score map blurred before the pick (an experiment).

    python bench/blurred_score.py --task smooth --sigma 2 --scenes 30 --workers 2 --out results/evaluations/blur2
    python bench/blurred_score.py --task smooth --sigma 0 --scenes 30 --workers 2 --out results/evaluations/blur0
    robot-app compare results/evaluations/blur2:action_field_blurred results/evaluations/blur0:action_field

A pull's outcome varies between its 1-pixel nudges as much as between different pulls (docs/expert_data.md, "What
a ranker can win"), so the pixel at the score map's peak may be a chance high of the network's estimate. Blurring
the score over the garment (``ActionFieldPolicy(score_blur_px=...)``, a Gaussian of ``--sigma`` policy pixels)
picks the centre of a region that scores high instead. Scenes, stop rule and rows are ``robot-app eval``'s (hard
long sleeves from seed 1,000,000; ``--task align``: 36 actions to the paper's target), so the folder pairs with its
folders; each runs on the runtime of the folder it pairs with (``BACKEND``). A trial here and one of an earlier
``robot-app eval`` folder made before Dec 25 are two draws of a scene (eval's restore left the solver's warm start
out; docs/simulation.md, "Known limitations"), so ``--sigma 0`` runs the shipped model through this same path: its trials
are the blurred ones' action for action until the blur first moves a pick.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from bench.align_trials import run_in_pool, seeds_to_run, trial_row

NAME = "action_field_blurred"
# The runtime of the folders these pair with: results/evaluations/smoothing (torch), align_hab_rgb (OpenVINO).
BACKEND = {"smooth": "torch", "align": "openvino"}
_POLICY = None  # the blurred action field, loaded once a worker


def _init(task: str, sigma: float) -> None:
    import os

    import torch

    from policies.action_field import check_score_blur
    from policies.registry import make_policy

    global _POLICY
    os.environ["OMP_NUM_THREADS"] = "1"
    torch.set_num_threads(1)
    _POLICY = make_policy("action_field", task=task, backend=BACKEND[task])
    _POLICY.score_blur_px = check_score_blur(sigma)


def _run(job: tuple[int, Path, str, str, str]) -> dict:
    from robot_app.sim_setup import make_sim_cell

    seed, out, task, garment, name = job
    cell = make_sim_cell(garment, None, "hard", seed, 400)
    return trial_row(cell, seed, _POLICY, name, out, task, garment)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", choices=("smooth", "align"), default="smooth")
    parser.add_argument("--sigma", type=float, default=2.0,
                        help="Gaussian sigma of the blur, policy pixels (0-8; 0: the shipped model unblurred, as a baseline)")
    parser.add_argument("--garment", default="long_sleeve", help="smoothing: the catalogue garment (hard crumples)")
    parser.add_argument("--scenes", type=int, default=30)
    parser.add_argument("--first-seed", type=int, default=1_000_000)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()
    if not 0 <= args.sigma <= 8:
        parser.error(f"--sigma {args.sigma} is outside 0-8 policy pixels")
    name = NAME if args.sigma > 0 else "action_field"  # 0: the shipped model through this same code path
    if args.task == "align" and args.garment != "long_sleeve":
        parser.error("--task align runs on the hard long sleeves, as robot-app eval --task align's tables do")
    seeds = seeds_to_run(args.out, args.first_seed, args.scenes,
                         {"policies": [name], "task": args.task, "category": args.garment, "sigma_px": args.sigma})
    if not seeds:
        print(f"{args.out}: all {args.scenes} scenes are done")
        return
    print(f"{len(seeds)} scenes to run, score blur sigma {args.sigma} px, task {args.task}", flush=True)
    run_in_pool(args.out, [(s, args.out, args.task, args.garment, name) for s in seeds], _run, args.workers, _init,
                (args.task, args.sigma))


if __name__ == "__main__":
    main()
