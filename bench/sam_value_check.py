"""Does the spatial action map's value hold at its own choice? Predicted against true gain, on fresh crumples.

    python bench/sam_value_check.py --checkpoint runs/sam_expert/last.pt --scenes 10 --out results/benchmarks/sam_value_check.txt

For each hard long sleeve (seeds from --first-seed, outside the training and evaluation ranges) the network
scores every pixel of its 80-copy stack and proposes its five best pulls (what a trial executes the first
of); it also scores the pulls the expert store labels at a state (the action field's top four, the
heuristic's top two, six uniform ones). Every pull is then run from the same snapshot and its true gain of
in-view coverage measured. A value network trained on labelled pulls only is fit where those pulls lie; its
arg-max over the whole stack may select where it over-rates pulls it never saw labelled.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")

from mock_hardware.cell import SimulationError
from bench.report import print_and_keep
from bench.scene import fresh_crumple
from policies.action_field import ActionFieldPolicy
from policies.heuristic import HeuristicPolicy
from policies.spatial_action_map import load_sam_checkpoint
from robot_app.oracle import OracleConfig, Proposer, camera_d_range_px, in_view_coverage

GROUPS = ("stack arg-max", "stack top 5", "store-like proposals")


def scene_rows(seed: int, sam, field, heuristic) -> dict[str, list[tuple[float, float]]] | None:
    """(predicted value / score_scale, true gain) of each group's pulls on one fresh crumple."""
    try:
        with fresh_crumple(seed) as scene:
            frame, mask = scene.frame, scene.mask
            stack_pulls = sam.act(frame, mask, k=5).candidates
            proposer = Proposer(OracleConfig(candidates=12, from_action_field=4, from_heuristic=2), field, heuristic,
                                camera_d_range_px(scene.cell))
            proposer.reseed(seed)
            proposals = [a for a, _ in proposer.proposals(frame, mask)]
            predicted = list(sam.values_of(frame, proposals))
            trier = scene.trier(in_view_coverage(scene.cell, scene.camera.ground_truth_mask))
            tried = trier.try_all([(a, i) for i, a in enumerate(stack_pulls + proposals)])
    except SimulationError:
        return None
    values = [a.score for a in stack_pulls] + predicted
    rows: dict[str, list[tuple[float, float]]] = {g: [] for g in GROUPS}
    for outcome in tried:
        i = outcome.proposer  # index into stack_pulls + proposals
        pair = (values[i] / 10.0, outcome.gain)  # values are in label units x score_scale (10)
        if i == 0:
            rows["stack arg-max"].append(pair)
        if i < len(stack_pulls):
            rows["stack top 5"].append(pair)
        else:
            rows["store-like proposals"].append(pair)
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", type=Path, required=True)
    parser.add_argument("--scenes", type=int, default=10)
    parser.add_argument("--first-seed", type=int, default=3_000_000)
    parser.add_argument("--out", type=Path)
    args = parser.parse_args()
    sam = load_sam_checkpoint(args.checkpoint)
    field, heuristic = ActionFieldPolicy.from_checkpoint(threads=1, backend="torch"), HeuristicPolicy()
    pooled: dict[str, list[tuple[float, float]]] = {g: [] for g in GROUPS}
    picked_among_proposals, proposal_best, proposal_mean = [], [], []
    lines = []
    for seed in range(args.first_seed, args.first_seed + args.scenes):
        rows = scene_rows(seed, sam, field, heuristic)
        if rows is None or not rows["store-like proposals"]:
            lines.append(f"seed {seed}: skipped (diverged or refused)")
            continue
        for g in GROUPS:
            pooled[g] += rows[g]
        p = np.array([r for r in rows["store-like proposals"] if np.isfinite(r[0])])
        picked_among_proposals.append(p[np.argmax(p[:, 0]), 1])
        proposal_best.append(p[:, 1].max())
        proposal_mean.append(p[:, 1].mean())
        top = rows["stack arg-max"][0] if rows["stack arg-max"] else (np.nan, np.nan)
        lines.append(f"seed {seed}: stack arg-max predicted {top[0]:+.3f}, true {top[1]:+.3f}; "
                     f"best-valued proposal true {picked_among_proposals[-1]:+.3f} (proposals' best {proposal_best[-1]:+.3f})")
        print(lines[-1], flush=True)
    summary = [f"{args.checkpoint}, {len(proposal_best)} fresh hard long sleeves (seeds from {args.first_seed}), "
               "gains of in-view coverage:"]
    for g in GROUPS:
        a = np.array([r for r in pooled[g] if np.isfinite(r[0])])
        if len(a):
            summary.append(f"  {g}: {len(a)} pulls, predicted {a[:, 0].mean():+.4f}, true {a[:, 1].mean():+.4f} "
                           f"± {a[:, 1].std(ddof=1) / np.sqrt(len(a)) if len(a) > 1 else 0:.4f}, "
                           f"correlation {np.corrcoef(a[:, 0], a[:, 1])[0, 1] if len(a) > 2 else float('nan'):+.2f}")
    summary.append(f"  best-valued of the store-like proposals: true {np.mean(picked_among_proposals):+.4f} "
                   f"(their mean {np.mean(proposal_mean):+.4f}, their best {np.mean(proposal_best):+.4f})")
    print_and_keep(summary, args.out, f"python bench/sam_value_check.py --checkpoint {args.checkpoint} --scenes "
                   f"{args.scenes} --first-seed {args.first_seed}", lines)


if __name__ == "__main__":
    main()
