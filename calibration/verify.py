"""Check a calibration: send the tip above pixels and measure how far off it is."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from calibration.calibration_file import CellCalibration
from calibration.table_mapping import pixel_to_plane
from calibration.plane import TablePlane
from drivers.errors import ConfigError
from drivers.types import CameraIntrinsics

# The tool pointing straight down, in the base frame.
TOOL_DOWN = np.diag([1.0, -1.0, -1.0])


@dataclass(frozen=True)
class VerifyRow:
    u: float
    v: float
    target_m: np.ndarray  # where the calibration puts the pixel on the table
    error_mm: float


@dataclass
class VerifyReport:
    rows: list[VerifyRow] = field(default_factory=list)

    @property
    def mean_mm(self) -> float:
        return float(np.mean([r.error_mm for r in self.rows])) if self.rows else float("nan")

    @property
    def max_mm(self) -> float:
        return float(np.max([r.error_mm for r in self.rows])) if self.rows else float("nan")


def parse_pixels(text: str) -> list[tuple[float, float]]:
    try:
        points = [tuple(float(x) for x in item.split(",")) for item in text.split(";") if item.strip()]
    except ValueError:
        raise ConfigError(f"--pixels must look like '320,240;400,260', not {text!r}") from None
    if not points or any(len(p) != 2 for p in points):
        raise ConfigError(f"--pixels must look like '320,240;400,260', not {text!r}")
    return points  # type: ignore[return-value]


def grid_pixels(intrinsics: CameraIntrinsics, columns: int = 5, rows: int = 4) -> list[tuple[float, float]]:
    """A grid over the middle of the view, where the garment lies (about 0.6 x 0.5 m of table)."""
    us = np.linspace(0.27, 0.73, columns) * (intrinsics.width - 1)
    vs = np.linspace(0.25, 0.75, rows) * (intrinsics.height - 1)
    return [(float(u), float(v)) for v in vs for u in us]


def hover_pose(point_m: np.ndarray, hover_m: float) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = TOOL_DOWN
    T[:3, 3] = np.asarray(point_m) + np.array([0.0, 0.0, hover_m])
    return T


def verify_sim(calibration: CellCalibration, cell, arm, pixels: list[tuple[float, float]], hover_m: float) -> VerifyReport:
    """On the simulated cell the truth is known: the pixel's ray through the scene's own camera."""
    T_truth = cell.config.T_base_camera_truth()
    table = TablePlane.horizontal(0.0)
    mapper = calibration.mapper()
    report = VerifyReport()
    for u, v in pixels:
        target = mapper.pixel_to_table(u, v)
        arm.move_to(hover_pose(target, hover_m))
        reached = arm.tcp_pose()[:3, 3] - np.array([0.0, 0.0, hover_m])
        truth = pixel_to_plane(u, v, cell.intrinsics(), T_truth, table)
        report.rows.append(VerifyRow(u, v, target, float(np.linalg.norm(reached - truth) * 1000.0)))
    return report


def verify_real(calibration: CellCalibration, arm, pixels: list[tuple[float, float]], hover_m: float, io) -> VerifyReport:
    """On the real cell a person measures: the tip hovers above each point, they type the offset."""
    mapper = calibration.mapper()
    report = VerifyReport()
    try:
        for u, v in pixels:
            target = mapper.pixel_to_table(u, v)
            arm.move_to(hover_pose(target, hover_m))
            answer = io.ask_value(f"pixel ({u:.0f}, {v:.0f}): how many mm is the tip from the mark? (Enter: skip)")
            if answer.strip():
                try:
                    report.rows.append(VerifyRow(u, v, target, float(answer)))
                except ValueError:
                    io.say(f"{answer!r} is not a number of millimetres; point skipped")
    finally:
        arm.move_clear()
    return report
