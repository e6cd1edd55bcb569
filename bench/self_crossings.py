"""Do garment layers pass through each other? Count them after crumpling and after pulls.

    python bench/self_crossings.py --garment tshirt --seeds 10 --pulls 10

A layer crossing is a mesh edge piercing a triangle three or more edges
away on the cloth (mock_hardware/intersections.py); nearer crossings are a
crease of the coarse mesh folded past itself, counted apart.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")

from bench.report import add_physics_argument
from bench.sim import random_pull_on_garment
from mock_hardware.cell import SimCell, SimulationError
from mock_hardware.crumple import crumple
from mock_hardware.garments import catalogue_outline
from mock_hardware.intersections import LAYER_MIN_HOPS, crossing_separations, hop_distances
from mock_hardware.physics import physics_with
from mock_hardware.pull import sim_pull


def counts(cell: SimCell, hops: np.ndarray) -> tuple[int, int]:
    """(all crossings, layer crossings: three or more edges apart) of the cell's garment now."""
    apart = crossing_separations(cell.vertices, cell.triangles, hops)
    return len(apart), int(np.sum(apart >= LAYER_MIN_HOPS))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--garment", default="tshirt")
    parser.add_argument("--difficulty", default="hard")
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--first-seed", type=int, default=1)
    parser.add_argument("--pulls", type=int, default=10)
    add_physics_argument(parser, "flex_radius_m=0.005; fine_timesteps_s=() turns the reruns at finer steps off")
    parser.add_argument("--pull-timestep", type=float, default=None, metavar="S",
                        help="step the pulls (not the crumples) at this timestep")
    args = parser.parse_args()
    changes = " ".join(args.physics)
    cell = SimCell(catalogue_outline(args.garment), physics=physics_with(args.physics))
    hops = hop_distances(cell.triangles, len(cell.vertices))
    rng = np.random.default_rng(0)
    after_crumple, crumpled_coverage, added, gains, pulls, blown = [], [], [], [], 0, 0
    t0 = time.perf_counter()
    print(time.strftime("%c"))
    print(f"{args.garment} {args.difficulty}, {len(cell.vertices)} vertices, seeds {args.first_seed}.."
          f"{args.first_seed + args.seeds - 1}, {args.pulls} random pulls each; physics changes {changes or 'none'}; "
          f"pulls at {1000 * (args.pull_timestep or cell.dt):g} ms")
    for seed in range(args.first_seed, args.first_seed + args.seeds):
        cell.reset()
        crumple(cell, args.difficulty, seed)
        total, layers = counts(cell, hops)
        after_crumple.append(layers)
        crumpled_coverage.append(cell.coverage())
        trace = [layers]
        for _ in range(args.pulls):
            start, theta, dist = random_pull_on_garment(cell, rng)
            before, coverage_before = cell.snapshot(), cell.coverage()
            try:
                with cell.timestep(args.pull_timestep or cell.dt):
                    sim_pull(cell, start, theta, dist)
            except SimulationError:
                blown += 1
                cell.restore(before)
                continue
            pulls += 1
            gains.append(cell.coverage() - coverage_before)
            now = cell.layer_crossings()  # counted by the pull already (mock_hardware/refine.py)
            added.append(now - trace[-1])
            trace.append(now)
        print(f"  seed {seed}: crossings after crumpling {total} ({layers} layer crossings); "
              f"layer crossings after each pull {trace[1:]}", flush=True)
    added_arr = np.array(added)
    print(f"layer crossings after crumpling: mean {np.mean(after_crumple):.1f}, "
          f"states with none {sum(c == 0 for c in after_crumple)}/{len(after_crumple)}")
    print(f"pulls that added layer crossings: {int(np.sum(added_arr > 0))}/{pulls} "
          f"(removed some: {int(np.sum(added_arr < 0))}; net change per pull {added_arr.mean():+.2f}); "
          f"blow-ups restored: {blown}; runs again at a finer step (crumples and pulls): {cell.fine_reruns}")
    print(f"coverage after crumpling {np.mean(crumpled_coverage):.3f}; random pulls' coverage change "
          f"{np.mean(gains):+.4f} +- {np.std(gains) / np.sqrt(max(len(gains), 1)):.4f}; {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
