"""Time the garment segmentation (frame in, mask out) on simulated frames: wall and CPU time per frame.

    python bench/segmentation.py --repeats 40

CPU time is the process's own (OpenCV on one thread here), so it holds on a machine shared with other jobs,
where wall time doubles whenever another process takes the core.
"""

from __future__ import annotations

import argparse
import statistics
import time

import cv2

from mock_hardware.drivers import MockCamera
from robot_app.sim_setup import make_sim_cell
from trials.segmentation import Background, segment


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=40)
    parser.add_argument("--garments", default="tshirt,long_sleeve,pants,towel")
    args = parser.parse_args()
    cv2.setNumThreads(1)
    print(f"garment       wall median ms  wall fastest ms  CPU median ms   ({args.repeats} frames each, hard crumple)")
    for garment in args.garments.split(","):
        with MockCamera(make_sim_cell(garment, None, "hard", 1_000_000)) as camera:
            background = Background.from_frame(camera.capture_background())
            frame = camera.capture()
        segment(frame, background)  # the background's one-off work
        wall, cpu = [], []
        for _ in range(args.repeats):
            w0, c0 = time.perf_counter(), time.process_time()
            segment(frame, background)
            wall.append((time.perf_counter() - w0) * 1e3)
            cpu.append((time.process_time() - c0) * 1e3)
        print(f"{garment:<13} {statistics.median(wall):14.1f}  {min(wall):15.1f}  {statistics.median(cpu):13.1f}")


if __name__ == "__main__":
    main()
