"""Mean coverage gain of each action of a trial, for evaluation folders' policies, over the scenes all of them ran.

    python bench/step_gains.py results/evaluations/sam_expert_magnified:spatial_action_map \
        results/evaluations/smoothing:heuristic results/evaluations/smoothing:action_field --category long_sleeve

A trial that stopped early keeps its last coverage (it gains 0 after its stop), as its final coverage does.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from robot_app.evaluation import read_results


def curves(folder: Path, policy: str, category: str, difficulty: str, max_actions: int) -> dict[int, np.ndarray]:
    out = {}
    for r in read_results(folder):
        if (r["policy"], r["category"], r["difficulty"]) == (policy, category, difficulty) and "coverages" in r:
            c = list(r["coverages"])[: max_actions + 1]
            out[r["seed"]] = np.array(c + [c[-1]] * (max_actions + 1 - len(c)))
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", help="FOLDER:POLICY")
    parser.add_argument("--category", default="long_sleeve")
    parser.add_argument("--difficulty", default="hard")
    parser.add_argument("--max-actions", type=int, default=10)
    args = parser.parse_args()
    runs = [(Path(r.rsplit(":", 1)[0]), r.rsplit(":", 1)[1]) for r in args.runs]
    by_run = [curves(f, p, args.category, args.difficulty, args.max_actions) for f, p in runs]
    seeds = sorted(set.intersection(*(set(c) for c in by_run)))
    print(f"{len(seeds)} {args.difficulty} {args.category} scenes all runs finished; mean gain of action 1, 2, ...")
    for (folder, policy), c in zip(runs, by_run):
        gains = np.diff(np.array([c[s] for s in seeds]), axis=1).mean(axis=0) if seeds else []
        print(f"{folder}:{policy}: " + " ".join(f"{g:+.3f}" for g in gains))


if __name__ == "__main__":
    main()
