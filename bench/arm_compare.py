"""The same pull from the same state, by the cell's own tip and by the UR driver.

Both arms press with the same force and slide the same distance in the same
direction from one restored snapshot; the coverage change (from the
simulator state), the distance slid and the peak force are compared pull by
pull. Outward pulls from near the outline, as a smoothing policy makes them.

    python bench/arm_compare.py --garment tshirt --seeds 0,1,2,3 --pulls 3 --out results/benchmarks/arm_compare.csv
"""

import argparse
import csv
import os
import statistics
import time
from pathlib import Path

import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")

from drivers.errors import RobotAppError
from drivers.types import PullCommand
from drivers.ur_arm import URArm
from mock_hardware.drivers import MockArm
from mock_hardware.ur_standin import T_WORLD_BASE, SimRTDE, standin_clock, standin_config, standin_interfaces
from robot_app.sim_setup import make_sim_cell


def outward_pulls(cell, rng: np.random.Generator, n: int, distance_m: float) -> list[tuple[np.ndarray, np.ndarray]]:
    """Start 3 cm inside a far-out vertex, pull away from the garment's centre."""
    verts = cell.vertices[:, :2]
    centre = verts.mean(axis=0)
    far = np.argsort(-np.linalg.norm(verts - centre, axis=1))[: max(20, n)]
    pulls = []
    for i in rng.choice(far, n, replace=False):
        out = verts[i] - centre
        out /= np.linalg.norm(out)
        pulls.append((verts[i] - 0.03 * out, out))
    return pulls


def write_rows(path: Path, rows: list[dict]) -> None:
    with path.open("w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--garment", default="tshirt")
    parser.add_argument("--difficulty", default="hard")
    parser.add_argument("--seeds", default="0,1,2,3")
    parser.add_argument("--pulls", type=int, default=3, help="pulls per seed, each from the crumpled state")
    parser.add_argument("--distance", type=float, default=0.12)
    parser.add_argument("--press", type=float, default=3.0)
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    rows = []
    for seed in (int(s) for s in args.seeds.split(",")):
        cell = make_sim_cell(args.garment, None, args.difficulty, seed, 400)
        start = cell.snapshot()
        initial = cell.coverage()
        mock = MockArm(cell)
        rtde = SimRTDE(cell)
        ur = URArm(standin_config(press_force_n=args.press), standin_interfaces(rtde), sleep=lambda s: None,
                   clock=standin_clock(rtde))
        ur.connect()
        for k, (xy, out) in enumerate(outward_pulls(cell, np.random.default_rng(seed), args.pulls, args.distance)):
            row = {"seed": seed, "pull": k, "initial": initial}
            world = PullCommand(np.array([xy[0], xy[1], 0.0]), np.array([out[0], out[1], 0.0]), args.distance, args.press)
            base = PullCommand((np.linalg.inv(T_WORLD_BASE) @ np.array([xy[0], xy[1], 0.0, 1.0]))[:3], world.direction_base,
                               args.distance, args.press)
            refused = ""
            for name, arm, command in (("mock", mock, world), ("ur", ur, base)):
                cell.restore(start)
                t0 = time.perf_counter()
                try:
                    result = arm.pull(command)
                except RobotAppError as exc:  # outside a workspace: compare only pulls both arms make
                    refused = f"{name}: {exc}"
                    break
                row[f"{name}_delta"] = cell.coverage() - initial
                row[f"{name}_slid_m"] = result.distance_slid_m
                row[f"{name}_max_force_n"] = result.max_force_n
                row[f"{name}_median_force_n"] = float(np.median(result.force_n)) if result.force_n.size else 0.0
                row[f"{name}_wall_s"] = time.perf_counter() - t0
                row[f"{name}_note"] = result.stop_reason
            if refused:
                print(f"seed {seed} pull {k}: skipped, {refused}", flush=True)
                continue
            rows.append(row)
            write_rows(args.out, rows)
            print(f"seed {seed} pull {k}: coverage change mock {row['mock_delta']:+.3f}  ur {row['ur_delta']:+.3f}   "
                  f"slid {row['mock_slid_m']:.3f} / {row['ur_slid_m']:.3f} m   peak force {row['mock_max_force_n']:.1f} / "
                  f"{row['ur_max_force_n']:.1f} N   wall {row['mock_wall_s']:.1f} / {row['ur_wall_s']:.1f} s", flush=True)
    for name in ("mock", "ur"):
        deltas = [r[f"{name}_delta"] for r in rows]
        print(f"{name}: mean coverage change {statistics.mean(deltas):+.4f} (sd {statistics.stdev(deltas):.4f}), "
              f"median force {statistics.median(r[f'{name}_median_force_n'] for r in rows):.2f} N, "
              f"median wall {statistics.median(r[f'{name}_wall_s'] for r in rows):.1f} s over {len(rows)} pulls")


if __name__ == "__main__":
    main()
