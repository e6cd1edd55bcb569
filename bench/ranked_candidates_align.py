"""Alignment trials that choose among the oracle's kinds of candidates by a pull ranker (an experiment).

    python bench/ranked_candidates_align.py --scenes 30 --workers 2 --out results/evaluations/align_ranked
    robot-app compare results/evaluations/align_ranked:ranked_candidates results/evaluations/align_soup3:action_field

At the plateau of its own alignment trials the model's four proposals gain +0.003 IoU a pull where the best of
the oracle's 12 candidates gains +0.032, and gradient boosting on simple features of a pull picks +0.025
(docs/alignment.md, "At its plateau"). This runs that choice in trials: each step proposes the shipped
alignment model's top four, the alignment heuristic's two and six uniform pulls (the oracle's candidates,
``robot_app/oracle.Proposer``), scores each with boosting trained on ``--store``'s labelled IoU changes (the
features of ``bench/pull_predictability.py``) and executes the best; with ``--after N`` the model's own pick
is executed for the first N actions, with ``--until M`` again from action M + 1 on (the ranker's choice for the
early actions only: ``--after 0 --until 10``). Scenes, stop rule and rows are ``robot-app eval --task align``'s, so the
folder pairs with its folders. Needs scikit-learn (not a dependency: ``pip install scikit-learn``).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from bench.align_trials import alignment_trial_row, run_in_pool, seeds_to_run
from bench.pull_predictability import pull_features, target_features
from policies.base import PolicyDecision, PullAction
from policies.geometry import PolicyImageSpec

NAME = "ranked_candidates"


def train_ranker(stores: list[Path]):
    """Gradient boosting from a pull's features to its IoU change, on every labelled pull of ``stores``."""
    from sklearn.ensemble import HistGradientBoostingRegressor

    from policies.store import DataStore

    features, gains = [], []
    for path in stores:
        store = DataStore.open(path)
        scenes, samples = store.read_scenes(), store.read_samples()
        features.append(np.hstack([pull_features(scenes, samples), target_features(scenes, samples)]))
        gains.append(samples["iou_delta"].astype(np.float64))
    model = HistGradientBoostingRegressor(max_iter=300, learning_rate=0.05, max_leaf_nodes=15, min_samples_leaf=40,
                                          random_state=0)
    return model.fit(np.vstack(features), np.concatenate(gains))


class RankedCandidates:
    """The oracle's candidates, the one the ranker scores highest executed at actions ``after`` + 1 to ``until``
    (the model's own pick at the others; ``until`` None: to the end)."""

    name = NAME

    def __init__(self, field_policy, proposer, ranker, spec: PolicyImageSpec, scale: float, after: int,
                 until: int | None = None) -> None:
        self.field_policy, self.proposer, self.ranker = field_policy, proposer, ranker
        self.spec, self.scale, self.after, self.until = spec, scale, after, until
        self.small_target: np.ndarray | None = None
        self.steps = 0

    def set_target(self, target_mask: np.ndarray) -> None:
        self.proposer.set_target(target_mask)
        self.small_target = self.spec.resize_mask(target_mask)
        self.steps = 0

    def act(self, frame, mask: np.ndarray, k: int = 5) -> PolicyDecision:
        t0 = time.perf_counter()
        decision = self.field_policy.act(frame, mask, k=max(k, 4))
        self.steps += 1
        if self.steps <= self.after or (self.until is not None and self.steps > self.until):
            return decision
        proposals = [a for a, _ in self.proposer.proposals(frame, mask, decision)]
        s = self.scale
        actions = np.array([((a.x_px + 0.5) / s - 0.5, (a.y_px + 0.5) / s - 0.5, a.theta_rad, a.distance_px / s)
                            for a in proposals], np.float32)
        scenes = {"mask": self.spec.resize_mask(mask)[None], "rgb": self.spec.resize_rgb(frame.rgb)[None],
                  "target": self.small_target[None]}
        samples = {"scene": np.zeros(len(actions), int), "action": actions}
        predicted = self.ranker.predict(np.hstack([pull_features(scenes, samples), target_features(scenes, samples)]))
        ranked = [PullAction(proposals[i].x_px, proposals[i].y_px, proposals[i].theta_rad, proposals[i].distance_px,
                             float(predicted[i])) for i in np.argsort(-predicted)]
        return PolicyDecision(ranked[0], ranked[: max(k, 1)], None, time.perf_counter() - t0)


_RANKER = None
_FIELD = None  # the alignment model, loaded once a worker


def _init(ranker) -> None:
    import os

    import torch

    from policies.registry import make_policy

    global _RANKER, _FIELD
    os.environ["OMP_NUM_THREADS"] = "1"
    torch.set_num_threads(1)
    _RANKER, _FIELD = ranker, make_policy("action_field", task="align")


def run_seed(seed: int, out: Path, after: int, until: int | None) -> dict:
    from policies.align_heuristic import AlignHeuristicPolicy
    from robot_app.oracle import OracleConfig, Proposer, camera_d_range_px, policy_pixel_px
    from robot_app.sim_setup import make_sim_cell

    spec = PolicyImageSpec()
    cell = make_sim_cell("long_sleeve", None, "hard", seed, 400)
    proposer = Proposer(OracleConfig(seed=0), _FIELD, AlignHeuristicPolicy(), camera_d_range_px(cell, spec))
    proposer.reseed(seed)
    policy = RankedCandidates(_FIELD, proposer, _RANKER, spec, policy_pixel_px(cell, spec), after, until)
    return alignment_trial_row(cell, seed, policy, NAME, out)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--store", type=Path, action="append", default=[],
                        help="alignment store(s) the ranker learns from (default data/long_sleeve_align_expert)")
    parser.add_argument("--scenes", type=int, default=30)
    parser.add_argument("--first-seed", type=int, default=1_000_000)
    parser.add_argument("--after", type=int, default=0, help="actions of the model's own pick before the ranker's")
    parser.add_argument("--until", type=int, default=None,
                        help="the model's own pick again after this many actions (default: the ranker's to the end)")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--out", type=Path, default=Path("results/evaluations/align_ranked"))
    args = parser.parse_args()
    if args.until is not None and args.until <= args.after:
        parser.error(f"--until {args.until} leaves the ranker no action after --after {args.after}")
    stores = args.store or [Path("data/long_sleeve_align_expert")]
    settings = {"policies": [NAME], "after": args.after, "stores": [str(s) for s in stores]}
    if args.until is not None:  # a folder made before --until existed resumes as it was
        settings["until"] = args.until
    seeds = seeds_to_run(args.out, args.first_seed, args.scenes, settings)
    if not seeds:
        print(f"{args.out}: all {args.scenes} scenes are done")
        return
    ranker = train_ranker(stores)
    print(f"ranker trained on {', '.join(map(str, stores))}; {len(seeds)} scenes to run", flush=True)
    run_in_pool(args.out, [(s, args.out, args.after, args.until) for s in seeds], _run, args.workers, _init,
                (ranker,))


def _run(job: tuple[int, Path, int, int | None]) -> dict:
    return run_seed(*job)


if __name__ == "__main__":
    main()
