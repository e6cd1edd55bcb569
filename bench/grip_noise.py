"""Where a nudged pull's different gain comes from: how much cloth the tip dragged.

    python bench/grip_noise.py --scenes 4 --out results/benchmarks/grip_noise.txt

`bench/gain_noise.py` found that a pull nudged by a millimetre gains as differently as two different pulls of a
state. This runs the same kind of nudges (start +-0.1 policy pixel, +-0.3 degrees, +-0.3 % of length) from the
same snapshot and, besides each try's gain, measures the grip: how many of the garment's vertices moved at least
half the slide, and how far the vertex that moved most near the start went (a fraction of the slide). If the
spread of the gain among one pull's nudges goes with the spread of the grip, the noise is the tip catching a
different part of the garment's mesh (its mean edge length is printed; the tip's radius is 1 cm).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from bench.report import add_physics_argument, print_and_keep
from bench.scene import fresh_crumple
from mock_hardware.cell import SimCell, SimulationError
from mock_hardware.physics import DEFAULT_PHYSICS, CellPhysics, physics_with
from policies.action_field import ActionFieldPolicy
from policies.heuristic import HeuristicPolicy
from robot_app.oracle import Outcome, nudged, policy_pixel_px


def grip(cell: SimCell, before_xyz: np.ndarray, outcome: Outcome) -> tuple[int, float]:
    """(vertices moved at least half the slide, the furthest move near the start as a fraction of the slide)."""
    cell.restore(outcome.after)
    moved = np.linalg.norm(cell.vertices[:, :2] - before_xyz[:, :2], axis=1)
    slide = max(outcome.command.distance_m, 1e-6)
    start = np.asarray(outcome.command.start_base[:2])
    near = np.linalg.norm(before_xyz[:, :2] - start, axis=1) < cell.physics.tip_radius_m + 0.01
    lead = float(moved[near].max() / slide) if near.any() else 0.0
    return int((moved >= 0.5 * slide).sum()), lead


def scene_rows(seed: int, nudges: int, field: ActionFieldPolicy, heuristic: HeuristicPolicy,
               physics: CellPhysics = DEFAULT_PHYSICS) -> tuple[list[np.ndarray], float] | None:
    """Per candidate pull: an array (tries, 4) of gain, dragged vertices, lead, refined; the mesh's edge length."""
    try:
        with fresh_crumple(seed, physics=physics) as scene:
            cell, frame, mask = scene.cell, scene.frame, scene.mask
            pixel_px = policy_pixel_px(scene.cell)
            pulls = field.act(frame, mask, k=2).candidates[:2] + heuristic.act(frame, mask, k=2).candidates[:2]
            trier = scene.trier()
            rng = np.random.default_rng([seed, 7])
            before_state = cell.snapshot()
            before_xyz = cell.vertices.copy()
            rows = []
            for pull in pulls:
                tries = [pull] + [nudged(pull, rng, pixel_px, 0.1) for _ in range(nudges)]
                row = []
                for action in tries:
                    reruns = cell.fine_reruns
                    outcome = trier.try_all([(action, 0)])
                    refined = float(cell.fine_reruns > reruns)  # ran again at a finer step (refine.py)
                    if outcome:
                        row.append((outcome[0].coverage_delta, *grip(cell, before_xyz, outcome[0]), refined))
                    cell.restore(before_state)
                if len(row) >= 3:
                    rows.append(np.array(row, dtype=float))
            return rows, cell.mesh.mean_edge_m
    except SimulationError:
        return None


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", type=int, default=4)
    parser.add_argument("--first-seed", type=int, default=3_000_000)
    parser.add_argument("--nudges", type=int, default=6)
    add_physics_argument(parser, "friction_cone=elliptic impratio=10 (crumples included)")
    parser.add_argument("--out", type=Path)
    args = parser.parse_args()
    physics = physics_with(args.physics)
    field, heuristic = ActionFieldPolicy.from_checkpoint(threads=1, backend="torch"), HeuristicPolicy()
    lines, pulls, edges, between = [], [], [], []
    for seed in range(args.first_seed, args.first_seed + args.scenes):
        got = scene_rows(seed, args.nudges, field, heuristic, physics)
        if not got:
            lines.append(f"seed {seed}: skipped (diverged or refused)")
            continue
        rows, edge = got
        edges.append(edge)
        if len(rows) >= 2:
            between.append(float(np.std([r[:, 0].mean() for r in rows], ddof=1)))
        for i, r in enumerate(rows):
            pulls.append(r)
            lines.append(f"seed {seed} pull {i}: gains {np.round(r[:, 0], 3).tolist()}; dragged vertices "
                         f"{r[:, 1].astype(int).tolist()}; lead {np.round(r[:, 2], 2).tolist()}; run again finer "
                         f"{r[:, 3].astype(int).tolist()}")
            print(lines[-1], flush=True)
    # Within one pull's nudges: centre each pull's values, then correlate over all tries.
    centred = np.concatenate([r - r.mean(axis=0) for r in pulls])
    corr_dragged = float(np.corrcoef(centred[:, 0], centred[:, 1])[0, 1])
    corr_lead = float(np.corrcoef(centred[:, 0], centred[:, 2])[0, 1])
    summary = [
        f"{len(pulls)} pulls on {len(edges)} hard long sleeves, {args.nudges} nudges each "
        f"(+-0.1 policy px, +-0.3 deg, +-0.3 %); physics changes: {' '.join(args.physics) or 'none'}",
        f"garment mesh: mean edge {100 * np.mean(edges):.2f} cm; tip radius 1 cm",
        f"sd of the gain over one pull's nudges: {np.mean([r[:, 0].std(ddof=1) for r in pulls]):.4f}",
        f"sd of the mean gain between a state's pulls (what ranking can win): {np.mean(between):.4f}",
        f"sd of the vertices dragged >= half the slide over one pull's nudges: "
        f"{np.mean([r[:, 1].std(ddof=1) for r in pulls]):.1f} (mean {np.mean([r[:, 1].mean() for r in pulls]):.1f})",
        f"sd of the lead vertex's move / slide over one pull's nudges: {np.mean([r[:, 2].std(ddof=1) for r in pulls]):.3f}"
        f" (mean {np.mean([r[:, 2].mean() for r in pulls]):.2f})",
        f"within a pull's nudges, correlation of the gain with the vertices dragged: {corr_dragged:+.2f}; "
        f"with the lead vertex's move: {corr_lead:+.2f}",
        f"tries run again at a finer step (refine.py): {np.mean(np.concatenate([r[:, 3] for r in pulls])):.0%}",
    ]
    changes = " ".join(args.physics)
    print_and_keep(summary, args.out, f"python bench/grip_noise.py --scenes {args.scenes} --first-seed "
                   f"{args.first_seed} --nudges {args.nudges}" + (f" --physics {changes}" if changes else ""), lines)


if __name__ == "__main__":
    main()
