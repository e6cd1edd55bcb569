"""Where the simulated cell's time goes, and what a change of the scene would buy.

For one crumpled state: MuJoCo's own per-stage timers per step during
random pulls, and the wall time and coverage change of the same pulls with
the scene's MJCF text edited (``--variant 'old=>new'``, repeatable), e.g.
another self-collision mode. Solver settings that can change at run time
are compared from the same restored state (``--iterations 20,10``).

    python bench/step_profile.py --garment tshirt --pulls 6
    python bench/step_profile.py --variant 'selfcollide="auto"=>selfcollide="none"'
    python bench/step_profile.py --iterations 20,10 --seeds 3
"""

from __future__ import annotations

import argparse
import time

import mujoco
import numpy as np

import mock_hardware.cell as cell_module
from bench.sim import random_pull_on_garment
from mock_hardware.cell import SimCell, SimulationError
from mock_hardware.crumple import crumple
from mock_hardware.garments import catalogue_outline
from mock_hardware.pull import sim_pull

STAGES = ("STEP", "POSITION", "POS_COLLISION", "COL_NARROW", "CONSTRAINT", "VELOCITY")


def make_cell(garment: str, variant: str | None) -> SimCell:
    original = cell_module.build_cell_xml
    if variant:
        old, new = variant.split("=>")

        def edited(*args, **kwargs) -> str:
            xml = original(*args, **kwargs)
            if old not in xml:
                raise SystemExit(f"{old!r} is not in the scene's MJCF text")
            return xml.replace(old, new)

        cell_module.build_cell_xml = edited
    try:
        return SimCell(catalogue_outline(garment), target_vertices=400)
    finally:
        cell_module.build_cell_xml = original


def profile(garment: str, variant: str | None, pulls: int, seed: int) -> None:
    cell = make_cell(garment, variant)
    t = time.perf_counter()
    crumple(cell, "hard", seed)
    crumple_s = time.perf_counter() - t
    snap = cell.snapshot()
    rng = np.random.default_rng(seed)
    walls, deltas, per_step = [], [], []
    stage_ms = {s: [] for s in STAGES}
    for _ in range(pulls):
        cell.restore(snap)
        before = cell.coverage()
        start, theta, distance = random_pull_on_garment(cell, rng)
        for k in range(len(cell.data.timer)):
            cell.data.timer[k].duration = 0.0
            cell.data.timer[k].number = 0
        t = time.perf_counter()
        try:
            sim_pull(cell, start, theta, distance)
        except SimulationError:
            continue
        walls.append(time.perf_counter() - t)
        deltas.append(cell.coverage() - before)
        steps = max(1, cell.data.timer[mujoco.mjtTimer.mjTIMER_STEP].number)
        per_step.append(walls[-1] / steps * 1000)
        for s in STAGES:
            stage_ms[s].append(cell.data.timer[getattr(mujoco.mjtTimer, f"mjTIMER_{s}")].duration / steps * 1000)
    print(f"{variant or 'the cell as configured'}")
    print(f"  crumple {crumple_s:.1f} s; pull median {np.median(walls) * 1000:.0f} ms over {len(walls)} pulls, "
          f"{np.median(per_step):.2f} ms per step")
    print("  per step, ms: " + ", ".join(f"{s.lower()} {np.median(v):.2f}" for s, v in stage_ms.items()))
    print(f"  coverage change: {np.round(deltas, 3).tolist()}")


def compare_iterations(garment: str, iterations: list[int], seeds: int, pulls: int) -> None:
    results = {n: ([], []) for n in iterations}
    for seed in range(seeds):
        cell = SimCell(catalogue_outline(garment), target_vertices=400)
        crumple(cell, "hard", seed)
        snap = cell.snapshot()
        rng = np.random.default_rng(seed)
        for _ in range(pulls):
            start, theta, distance = random_pull_on_garment(cell, rng)
            outcome = {}
            for n in iterations:
                cell.model.opt.iterations = n
                cell.restore(snap)
                before = cell.coverage()
                t = time.perf_counter()
                try:
                    sim_pull(cell, start, theta, distance)
                except SimulationError:
                    break
                outcome[n] = (time.perf_counter() - t, cell.coverage() - before)
            if len(outcome) == len(iterations):  # keep pulls every setting finished
                for n, (wall, delta) in outcome.items():
                    results[n][0].append(wall)
                    results[n][1].append(delta)
    base = np.array(results[iterations[0]][1])
    for n in iterations:
        walls, deltas = results[n]
        line = f"  {n:3d} solver iterations: pull median {np.median(walls) * 1000:.0f} ms, mean coverage change {np.mean(deltas):+.4f}"
        if n != iterations[0]:
            d = np.asarray(deltas)
            line += f"; vs {iterations[0]}: mean |difference| {np.abs(d - base).mean():.4f}, correlation {np.corrcoef(base, d)[0, 1]:.2f}"
        print(line)
    print(f"  ({len(base)} pulls from {seeds} hard {garment} states)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--garment", default="tshirt")
    parser.add_argument("--pulls", type=int, default=6)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--seeds", type=int, default=3, help="crumpled states for --iterations")
    parser.add_argument("--variant", action="append", default=[], help="'old=>new' edit of the scene's MJCF text")
    parser.add_argument("--iterations", default="", help="comma-separated solver iteration counts to compare")
    args = parser.parse_args()
    if args.iterations:
        compare_iterations(args.garment, [int(n) for n in args.iterations.split(",")], args.seeds, max(1, args.pulls // 2))
        return
    for variant in [None, *args.variant]:
        profile(args.garment, variant, args.pulls, args.seed)


if __name__ == "__main__":
    main()
