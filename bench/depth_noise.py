"""What a stereo camera's depth error does to the trial's segmentation, its coverage and the policy's height input.

    python bench/depth_noise.py --scenes 6 --out results/benchmarks/depth_noise.txt
    python bench/depth_noise.py --scenes 6 --random-appearance --out results/benchmarks/depth_noise_random_appearance.txt

Hard crumples of long sleeves and tshirts (evaluation seeds) seen by the simulated camera with its exact depth and
with the error of mock_hardware/depth_noise.py at each --rms-mm (at the table, 1.25 m below the camera; a
RealSense D415/D435 errs about 3-6 mm there before its filters). The background is made of 15 noisy
captures, as `robot-app camera background` takes it (their median, and each pixel's spread, which sets the
segmentation's height threshold where it is over 4 mm / 3.5). Per level: the segmented mask's IoU with the simulator's
own mask, the coverage the trial would measure less the one it measures with exact depth, and the RMS error of
the height map at the policy's resolution (128 x 96), on the garment and on the bare table. With
--random-appearance the garments and table take the colours and light of `run-trial --random-appearance`, some
near the table's colour, where the mask leans on the height cue.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from bench.report import print_and_keep
from calibration.plane import height_map
from mock_hardware.depth_noise import DepthNoise
from mock_hardware.drivers import MockCamera
from policies.geometry import PolicyImageSpec
from robot_app.sim_setup import make_sim_cell
from trials.coverage import mask_coverage
from trials.segmentation import BACKGROUND_CAPTURES, Background, segment


def scene_rows(garment: str, seed: int, levels_m: list[float], spec: PolicyImageSpec,
               random_appearance: bool = False) -> list[tuple]:
    """(level, IoU, coverage less exact-depth coverage, height RMS error on garment, on table) per level."""
    cell = make_sim_cell(garment, None, "hard", seed, random_appearance=random_appearance)
    T = cell.camera.T_world_camera()
    with MockCamera(cell) as exact:
        truth_mask = exact.ground_truth_mask()
        frame, background = exact.capture(), exact.capture_background()
    exact_cov = mask_coverage(segment(frame, Background.from_frame(background)).mask, cell.flat_area_m2,
                              frame.depth_m, frame.intrinsics)
    exact_height = spec.resize_height(height_map(frame.depth_m, frame.intrinsics, T))
    on_garment = spec.resize_mask(truth_mask)
    rows = []
    for level in levels_m:
        with MockCamera(cell, depth_noise=DepthNoise(level, seed=seed)) as noisy:
            bg = Background.from_frames([noisy.capture_background() for _ in range(BACKGROUND_CAPTURES)])
            shot = noisy.capture()
        mask = segment(shot, bg).mask
        iou = (mask & truth_mask).sum() / max((mask | truth_mask).sum(), 1)
        cov = mask_coverage(mask, cell.flat_area_m2, shot.depth_m, shot.intrinsics) - exact_cov
        err = spec.resize_height(height_map(shot.depth_m, shot.intrinsics, T)) - exact_height
        rows.append((level, float(iou), float(cov), float(np.sqrt(np.mean(err[on_garment] ** 2))),
                     float(np.sqrt(np.mean(err[~on_garment] ** 2)))))
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scenes", type=int, default=6, help="hard crumples per garment")
    parser.add_argument("--garments", default="long_sleeve,tshirt")
    parser.add_argument("--rms-mm", default="0,1,2,3,4,6")
    parser.add_argument("--random-appearance", action="store_true")
    parser.add_argument("--out", type=Path)
    args = parser.parse_args()
    levels = [float(v) / 1000 for v in args.rms_mm.split(",")]
    spec = PolicyImageSpec(128, 96)
    rows = [r for g in args.garments.split(",") for s in range(1_000_000, 1_000_000 + args.scenes)
            for r in scene_rows(g, s, levels, spec, args.random_appearance)]
    summary = ["rms at table mm  mask IoU (min)   coverage error (worst)   height RMS error mm: garment  table"]
    for level in levels:
        at = np.array([r[1:] for r in rows if r[0] == level])
        worst = at[np.argmax(np.abs(at[:, 1])), 1]
        summary.append(f"{level * 1000:15.1f}  {at[:, 0].mean():.3f} ({at[:, 0].min():.3f})   {at[:, 1].mean():+.3f} ({worst:+.3f})"
                       f"            {at[:, 2].mean() * 1000:24.2f}  {at[:, 3].mean() * 1000:5.2f}")
    looks = "random appearances" if args.random_appearance else "the cell's colours"
    summary.append(f"{len(rows) // len(levels)} scenes ({args.garments}, hard, seeds from 1,000,000, {looks}); "
                   "background from 15 noisy captures")
    print_and_keep(summary, args.out, f"python bench/depth_noise.py --scenes {args.scenes} --garments {args.garments} "
                   f"--rms-mm {args.rms_mm}" + (" --random-appearance" if args.random_appearance else ""))


if __name__ == "__main__":
    main()
