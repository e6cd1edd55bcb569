"""Does the pressed tip drag the cloth under it? Pulls on one flat layer, at starts a few millimetres apart.

    python bench/tip_grip.py --out results/benchmarks/tip_grip.txt
    python bench/tip_grip.py --physics friction_cone=elliptic impratio=10 --out results/benchmarks/tip_grip_elliptic.txt

A flat towel lies on the table; the tip presses (3 N, force mode) at --starts points spread over 6 cm across the
middle and slides --slide-cm. A rubber tip on one layer of cotton grips it (tip-cloth friction 1.5, cloth-table
0.2): the cloth under the tip should follow the whole slide, dragging the towel with it, wherever the press
lands. The figure is how far the cloth within 2 cm of the start moved, as a fraction of the tip's slide; its
spread over starts 5 mm apart is a grip that depends on where the press meets the mesh.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from bench.report import add_physics_argument, print_and_keep
from mock_hardware.cell import SimCell
from mock_hardware.physics import physics_with
from mock_hardware.pull import SimPullConfig, sim_pull
from mock_hardware.scene import SimCameraConfig
from robot_app.sim_setup import garment_outline


def follow_fractions(cell: SimCell, starts_x_m: np.ndarray, slide_m: float) -> list[tuple[float, float, float]]:
    """Per start: (cloth near the start moved / tip slid, towel's mean move / tip slid, tip slid in m)."""
    cell.settle(1.0)
    flat, before = cell.snapshot(), cell.vertices.copy()
    rows = []
    for x in starts_x_m:
        cell.restore(flat)
        start = np.array([x, 0.0])
        result = sim_pull(cell, start, 0.0, slide_m, SimPullConfig())
        moved = np.linalg.norm(cell.vertices[:, :2] - before[:, :2], axis=1)
        near = np.linalg.norm(before[:, :2] - start, axis=1) < 0.02
        slid = max(result.distance_slid_m, 1e-9)
        rows.append((float(moved[near].max() / slid), float(moved.mean() / slid), result.distance_slid_m))
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--starts", type=int, default=13)
    parser.add_argument("--slide-cm", type=float, default=5.0)
    parser.add_argument("--vertices", type=int, default=400)
    add_physics_argument(parser)
    parser.add_argument("--out", type=Path)
    args = parser.parse_args()
    physics = physics_with(args.physics)
    cell = SimCell(garment_outline("towel", None, 0, SimCameraConfig()), physics=physics,
                   target_vertices=args.vertices)
    starts = np.linspace(-0.03, 0.03, args.starts)
    t0 = time.perf_counter()
    rows = follow_fractions(cell, starts, args.slide_cm / 100)
    seconds = time.perf_counter() - t0
    lines = [f"start x {100 * x:+.1f} cm: cloth under the tip followed {near:.2f} of the slide, the towel {whole:.2f}; "
             f"tip slid {100 * slid:.2f} cm" for x, (near, whole, slid) in zip(starts, rows)]
    near = np.array([r[0] for r in rows])
    summary = [
        f"flat towel, {len(cell.vertices)} vertices (mean edge {100 * cell.mesh.mean_edge_m:.2f} cm), tip radius "
        f"{100 * physics.tip_radius_m:.0f} cm, {args.starts} presses over 6 cm, {args.slide_cm:g} cm slides; "
        f"physics changes: {' '.join(args.physics) or 'none'}",
        f"cloth under the tip followed the slide by: mean {near.mean():.2f}, min {near.min():.2f}, max {near.max():.2f}",
        f"the towel's mean move / slide: {np.mean([r[1] for r in rows]):.2f}",
        f"{seconds / len(rows):.2f} s a pull",
    ]
    changes = " ".join(args.physics)
    print_and_keep(summary, args.out, f"python bench/tip_grip.py --starts {args.starts} --slide-cm {args.slide_cm:g} "
                   f"--vertices {args.vertices}" + (f" --physics {changes}" if changes else ""), lines)


if __name__ == "__main__":
    main()
