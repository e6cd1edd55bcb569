"""Coverage distribution of crumpled states over many seeds.

    python bench/crumple_stats.py --garment tshirt --seeds 50 --out results/benchmarks/crumple_tshirt.csv
"""

import argparse
import csv
import os
import statistics
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

from mock_hardware.cell import SimCell
from mock_hardware.crumple import crumple
from mock_hardware.garments import catalogue_outline

if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--garment", default="tshirt")
    parser.add_argument("--seeds", type=int, default=50)
    parser.add_argument("--difficulties", default="hard,easy")
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    cell = SimCell(catalogue_outline(args.garment))
    summary, crossed, refined = {}, {}, {}
    with args.out.open("w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(["garment", "difficulty", "seed", "coverage", "layer_crossings", "refined", "seconds"])
        for difficulty in args.difficulties.split(","):
            values, crossed[difficulty], refined[difficulty] = [], 0, 0
            for seed in range(args.seeds):
                t, reruns = time.perf_counter(), cell.fine_reruns
                crumple(cell, difficulty, seed)
                reruns = cell.fine_reruns - reruns  # made again at a finer step (mock_hardware/refine.py)
                refined[difficulty] += int(reruns > 0)
                cov = cell.coverage()
                values.append(cov)
                layers = cell.layer_crossings()  # counted by the crumple already (mock_hardware/refine.py)
                crossed[difficulty] += int(layers > 0)
                writer.writerow([args.garment, difficulty, seed, f"{cov:.4f}", layers, reruns, f"{time.perf_counter() - t:.2f}"])
                fh.flush()
            summary[difficulty] = values
    for difficulty, values in summary.items():
        q = statistics.quantiles(values, n=10)
        lo, hi = (0.3, 0.65) if difficulty == "hard" else (0.65, 0.9)
        inside = sum(lo <= v <= hi for v in values) / len(values)
        print(f"{args.garment} {difficulty}: n={len(values)} mean {statistics.mean(values):.3f} "
              f"p10 {q[0]:.3f} median {statistics.median(values):.3f} p90 {q[-1]:.3f}; "
              f"{inside:.0%} inside [{lo}, {hi}]; {crossed[difficulty]} with a layer through another; "
              f"{refined[difficulty]} made again at a finer step")
