"""How far alignment trials turn the garment toward the target's orientation (an experiment).

    python bench/align_yaw.py --policy action_field --scenes 30 --workers 2 --out results/evaluations/align_yaw
    python bench/align_yaw.py --policy oracle --scenes 4 --workers 2 --out results/evaluations/align_yaw_oracle
    python bench/align_yaw.py --summary results/evaluations/align_yaw --summary results/evaluations/align_yaw_oracle
    python bench/align_yaw.py --turn-test --report results/benchmarks/align_turn_test.txt
    python bench/align_yaw.py --store-shapes data/long_sleeve_align_expert_r2 --report results/benchmarks/align_store_shapes.txt

The paper's target has the neck pointing right; a hard crumple ends with a yaw drawn uniformly in +-180 degrees
(mock_hardware/crumple.py). Each trial (the scenes, stop rule and rows of ``robot-app eval --task align``) records
the garment's yaw error against the target at its start and its end: the in-plane rotation that best carries
the flat mesh onto the cloth's vertices (2-D Kabsch, reflections excluded), the simulator's privileged view.
``flat_iou_at_start_yaw`` is the IoU with the target of the garment laid perfectly flat at the target's centre
but at the start's yaw error: what a policy that could not turn the garment, and did not re-lay its sleeves
across the body, would reach. ``--turn-test`` measures how far one pull turns and moves a flat long sleeve;
``--store-shapes`` how much of the garment's mask lies inside the target, and how large it is, at the labelled
states of alignment stores (what the rest of the IoU is made of).
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from pathlib import Path

import cv2
import numpy as np

from bench.align_trials import alignment_trial_row, run_in_pool, seeds_to_run
from bench.report import print_and_keep

# The garment frame has its neck at +y; the paper's target turns it to +x (policies/targets.py: yaw - 90).
GARMENT_FRAME_NECK_DEG = 90.0
_POLICY = None  # a learned or baseline policy, loaded once a worker (the oracles are built per scene)


def wrap_deg(angle: float) -> float:
    """An angle in degrees, wrapped into [-180, 180)."""
    return (angle + 180.0) % 360.0 - 180.0


def garment_yaw_deg(rest_xy: np.ndarray, xy: np.ndarray) -> float:
    """The rotation (degrees, counter-clockwise) that best carries the flat mesh ``rest_xy`` onto the cloth's
    vertices ``xy`` (both (V, 2)): 2-D Kabsch on the centred points, a reflection excluded."""
    a, b = rest_xy - rest_xy.mean(axis=0), xy - xy.mean(axis=0)
    u, _, vt = np.linalg.svd(a.T @ b)
    d = np.sign(np.linalg.det(vt.T @ u.T))
    rotation = vt.T @ np.diag([1.0, d]) @ u.T
    return float(np.degrees(np.arctan2(rotation[1, 0], rotation[0, 0])))


def yaw_error_deg(cell, target_yaw_deg: float = 0.0) -> float:
    """How far the cloth's neck points from the target's (degrees, wrapped): the paper's target is 0 (+x)."""
    yaw = garment_yaw_deg(cell.mesh.vertices_m[:, :2], cell.vertices[:, :2])
    return wrap_deg(yaw + GARMENT_FRAME_NECK_DEG - target_yaw_deg)


def flat_iou_turned(polygon_m: np.ndarray, turn_deg: float, pixel_m: float = 0.004) -> float:
    """IoU of a flat outline with itself turned by ``turn_deg`` about its centroid (rasterised)."""
    centred = polygon_m - polygon_m.mean(axis=0)
    size = int(np.ceil(2 * np.abs(centred).max() / pixel_m)) + 4

    def raster(angle_deg: float) -> np.ndarray:
        a = np.radians(angle_deg)
        turned = centred @ np.array([[np.cos(a), np.sin(a)], [-np.sin(a), np.cos(a)]])  # counter-clockwise
        mask = np.zeros((size, size), np.uint8)
        cv2.fillPoly(mask, [np.round(turned / pixel_m + size / 2).astype(np.int32)], 1)
        return mask.astype(bool)

    a, b = raster(0.0), raster(turn_deg)
    return float((a & b).sum() / (a | b).sum())


def _init(name: str) -> None:
    import os

    import torch

    from robot_app.trial_setup import make_policy

    global _POLICY
    os.environ["OMP_NUM_THREADS"] = "1"
    torch.set_num_threads(1)
    _POLICY = None if name.startswith("oracle") else make_policy(name, task="align", backend="openvino")


def _run(job: tuple[int, Path, str]) -> dict:
    from robot_app.sim_setup import make_sim_cell
    from robot_app.trial_setup import make_policy

    seed, out, name = job
    cell = make_sim_cell("long_sleeve", None, "hard", seed, 400)
    start = yaw_error_deg(cell)
    # The oracles draw their random candidates from the scene's own stream (as robot-app eval builds them).
    policy = _POLICY if _POLICY is not None else make_policy(name, seed, None, "openvino", "align")
    row = alignment_trial_row(cell, seed, policy, name, out)
    return {**row, "yaw_start_deg": start, "yaw_end_deg": yaw_error_deg(cell),
            "flat_iou_at_start_yaw": flat_iou_turned(cell.outline.polygon_m, start)}


def summary(folders: list[Path]) -> str:
    lines = ["| trials | n | mean abs turn (deg) | largest | IoU after 36 | flat IoU at the start's yaw "
             "| IoU, end error <= 45 deg | 45-135 | > 135 |", "| --- " * 9 + "|"]
    for folder in folders:
        rows = [json.loads(line) for line in (folder / "results.jsonl").read_text().splitlines()]
        for name in sorted({r["policy"] for r in rows}):
            mine = [r for r in rows if r["policy"] == name]
            turns = [abs(wrap_deg(r["yaw_end_deg"] - r["yaw_start_deg"])) for r in mine]
            ious = [r["ious"][-1] for r in mine]

            def bucket(lo: float, hi: float) -> str:
                got = [r["ious"][-1] for r in mine if lo < abs(r["yaw_end_deg"]) <= hi]
                return f"{statistics.mean(got):.3f} (n={len(got)})" if got else "-"

            lines.append(f"| {folder}:{name} | {len(mine)} | {statistics.mean(turns):.1f} | {max(turns):.1f} | "
                         f"{statistics.mean(ious):.3f} | {statistics.mean(r['flat_iou_at_start_yaw'] for r in mine):.3f} "
                         f"| {bucket(-1, 45)} | {bucket(45, 135)} | {bucket(135, 181)} |")
    return "\n".join(lines)


# Bands of actions before a stored state, over an alignment trial's 36.
SHAPE_BANDS = ((0, 0), (1, 5), (6, 14), (15, 25), (26, 35))


def store_shapes(stores: list[Path]) -> str:
    """At an alignment store's labelled states, by who rolled them out and after how many actions: the IoU with
    the target, the share of the garment's mask inside the target, and the mask's area over the target's."""
    from policies.store import ROLLOUTS, DataStore

    lines = ["| store | rollout | actions before | states | IoU | mask inside the target | mask area / target's |",
             "| --- " * 7 + "|"]
    for path in stores:
        scenes = DataStore.open(path).read_scenes()
        mask, target = scenes["mask"], scenes["target"]
        inside = (mask & target).sum(axis=(1, 2))
        area, target_area = mask.sum(axis=(1, 2)), target.sum(axis=(1, 2))
        iou = inside / np.maximum(area + target_area - inside, 1)
        share, ratio = inside / np.maximum(area, 1), area / np.maximum(target_area, 1)
        for index, rollout in enumerate(ROLLOUTS):
            for lo, hi in SHAPE_BANDS:
                keep = (scenes["rollout"] == index) & (scenes["step"] >= lo) & (scenes["step"] <= hi)
                if keep.sum() >= 5:
                    lines.append(f"| {path.name} | {rollout} | {lo}-{hi} | {int(keep.sum())} | {iou[keep].mean():.3f} "
                                 f"| {share[keep].mean():.3f} | {ratio[keep].mean():.3f} |")
    return "\n".join(lines)


def turn_test(seed: int = 5) -> str:
    """One pull on a flat long sleeve: how far it moves the centroid and turns the garment."""
    from mock_hardware.pull import sim_pull
    from robot_app.sim_setup import make_sim_cell

    cell = make_sim_cell("long_sleeve", None, "flat", seed, 400)
    snap, rest = cell.snapshot(), cell.mesh.vertices_m[:, :2]
    xy = cell.vertices[:, :2]
    centre, yaw0 = xy.mean(axis=0), garment_yaw_deg(rest, xy)
    far = xy[np.argmax(np.linalg.norm(xy - centre, axis=1))] - centre  # a sleeve's end
    across = np.arctan2(far[1], far[0]) + np.pi / 2
    side = np.array([np.cos(across - np.pi / 2), np.sin(across - np.pi / 2)])  # along the sleeve's direction
    pulls = [("from the centre, along the sleeve", centre, across - np.pi / 2),
             ("from the centre, across", centre, across),
             ("8 cm out from the centre, across", centre + 0.08 * side, across),
             ("at the sleeve's end, across", centre + 0.9 * far, across)]
    lines = [f"flat long sleeve (seed {seed}), extent {np.ptp(xy, axis=0).round(3).tolist()} m; one pull each, "
             "from the same flat state", "| pull | length (m) | centroid moved (cm) | turned (deg) | coverage after |",
             "| --- | --- | --- | --- | --- |"]
    for label, start, theta in pulls:
        for length in (0.1, 0.2):
            cell.restore(snap)
            sim_pull(cell, start, float(theta), length)
            after = cell.vertices[:, :2]
            lines.append(f"| {label} | {length} | {100 * np.linalg.norm(after.mean(axis=0) - centre):.1f} | "
                         f"{wrap_deg(garment_yaw_deg(rest, after) - yaw0):+.1f} | {cell.coverage():.3f} |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--policy", default="action_field", help="action_field, heuristic, random, oracle, ...")
    parser.add_argument("--scenes", type=int, default=30)
    parser.add_argument("--first-seed", type=int, default=1_000_000)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--out", type=Path, help="folder of the trials' rows (resumes)")
    parser.add_argument("--summary", type=Path, action="append", default=[], help="print the table of these folders")
    parser.add_argument("--turn-test", action="store_true", help="how far one pull turns a flat long sleeve")
    parser.add_argument("--store-shapes", type=Path, action="append", default=[],
                        help="the mask's share inside the target and area at an alignment store's states")
    parser.add_argument("--report", type=Path, help="also write the printed table to this file")
    args = parser.parse_args()
    command = "python bench/align_yaw.py " + " ".join(sys.argv[1:])
    if args.turn_test:
        print_and_keep(turn_test().splitlines(), args.report, command)
        return
    if args.store_shapes:
        print_and_keep(store_shapes(args.store_shapes).splitlines(), args.report, command)
        return
    if args.summary:
        print_and_keep(summary(args.summary).splitlines(), args.report, command)
        return
    if args.out is None:
        parser.error("give --out (a folder for the trials), --summary FOLDER or --turn-test")
    seeds = seeds_to_run(args.out, args.first_seed, args.scenes, {"policies": [args.policy], "yaw": True})
    if not seeds:
        print(f"{args.out}: all {args.scenes} scenes are done")
    else:
        run_in_pool(args.out, [(s, args.out, args.policy) for s in seeds], _run, args.workers, _init, (args.policy,))
    print_and_keep(summary([args.out]).splitlines(), args.report, command)


if __name__ == "__main__":
    main()
