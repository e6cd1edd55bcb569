"""How much of a pull's coverage gain a policy could know: the same pull nudged slightly, from the same state.

    python bench/gain_noise.py --scenes 8 --out results/benchmarks/gain_noise.txt

For each hard long sleeve (seeds from --first-seed, outside the training and evaluation ranges) it takes the
action field's top four and the heuristic's top two pulls of the fresh crumple, and runs each as given and
nudged --nudges times (start +-1 policy pixel, direction +-3 degrees, length +-3 %), every run from the same
restored snapshot. A policy sees the image, and an image cannot tell a pull from its nudge: the spread of gains
among the nudges of one pull is noise no policy can rank by; the spread between different pulls of one state is
what ranking can win. The oracle picks its best of 16 on both at once.
"""

from __future__ import annotations

import argparse
import statistics
from pathlib import Path

import numpy as np

from bench.report import print_and_keep
from bench.scene import fresh_crumple
from mock_hardware.cell import SimulationError
from policies.action_field import ActionFieldPolicy
from policies.heuristic import HeuristicPolicy
from robot_app.oracle import nudged, policy_pixel_px


def scene_gains(seed: int, nudges: int, field: ActionFieldPolicy, heuristic: HeuristicPolicy, scale: float = 1.0
                ) -> list[list[float]] | None:
    """Per candidate pull: its gain as given, then its nudges' gains (None if the crumple diverged)."""
    try:
        with fresh_crumple(seed) as scene:
            frame, mask = scene.frame, scene.mask
            pixel_px = policy_pixel_px(scene.cell)
            pulls = field.act(frame, mask, k=4).candidates[:4] + heuristic.act(frame, mask, k=2).candidates[:2]
            trier = scene.trier()
            rng = np.random.default_rng([seed, 5])
            out = []
            for pull in pulls:
                tries = [pull] + [nudged(pull, rng, pixel_px, scale) for _ in range(nudges)]
                outcomes = trier.try_all([(a, 0) for a in tries])
                if len(outcomes) == len(tries):
                    out.append([o.coverage_delta for o in outcomes])
            return out
    except SimulationError:
        return None


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", type=int, default=8)
    parser.add_argument("--first-seed", type=int, default=3_000_000)
    parser.add_argument("--nudges", type=int, default=4)
    parser.add_argument("--scale", type=float, default=1.0, help="size of the nudges (1: 1 px, 3 deg, 3 %%)")
    parser.add_argument("--out", type=Path)
    args = parser.parse_args()
    field, heuristic = ActionFieldPolicy.from_checkpoint(threads=1, backend="torch"), HeuristicPolicy()
    within, between, best_minus_mean, lines = [], [], [], []
    for seed in range(args.first_seed, args.first_seed + args.scenes):
        gains = scene_gains(seed, args.nudges, field, heuristic, args.scale)
        if not gains or len(gains) < 2:
            lines.append(f"seed {seed}: skipped (diverged or refused)")
            continue
        g = np.array(gains)  # (pulls, 1 + nudges)
        within.append(float(np.mean(g.std(axis=1, ddof=1))))
        between.append(float(g.mean(axis=1).std(ddof=1)))
        best_minus_mean.append(float(g.max() - g.mean()))
        lines.append(f"seed {seed}: gains as given {np.round(g[:, 0], 3).tolist()}; sd over nudges of each pull "
                     f"{np.round(g.std(axis=1, ddof=1), 3).tolist()}")
        print(lines[-1], flush=True)
    summary = [
        f"{len(within)} hard long sleeves, {args.nudges} nudges per pull (start +-{args.scale:g} policy px, "
        f"+-{3 * args.scale:g} deg, +-{3 * args.scale:g} %), "
        "6 pulls a state (action field top 4, heuristic top 2)",
        f"sd of a pull's gain over its nudges (noise no image can rank): {statistics.mean(within):.4f}",
        f"sd of the mean gain between a state's pulls (what ranking can win): {statistics.mean(between):.4f}",
        f"best try of a state minus its mean (what a best-of-all-tries oracle gets): {statistics.mean(best_minus_mean):.4f}",
    ]
    print_and_keep(summary, args.out, f"python bench/gain_noise.py --scenes {args.scenes} --first-seed "
                   f"{args.first_seed} --nudges {args.nudges} --scale {args.scale:g}", lines)


if __name__ == "__main__":
    main()
