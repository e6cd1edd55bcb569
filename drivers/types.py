"""Plain data that crosses the driver boundary.

Conventions (see DESIGN.md): poses are 4x4 matrices in metres named by
frames (``T_base_tcp``); images are HxWx3 uint8 RGB; depth is float32
metres with 0 where unknown; image x is the column, y the row, and
``theta`` is measured in the image from +x towards +y.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole intrinsics of the colour stream (depth is aligned to it)."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    # OpenCV order (k1, k2, p1, p2, k3); zeros for an ideal camera.
    distortion: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0)

    @property
    def matrix(self) -> np.ndarray:
        return np.array(
            [[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]]
        )

    def scaled(self, width: int, height: int) -> "CameraIntrinsics":
        """The same camera seen at another resolution (a resize, not a crop)."""
        sx, sy = width / self.width, height / self.height
        return CameraIntrinsics(
            width,
            height,
            self.fx * sx,
            self.fy * sy,
            (self.cx + 0.5) * sx - 0.5,
            (self.cy + 0.5) * sy - 0.5,
            self.distortion,
        )


@dataclass(frozen=True)
class Frame:
    """One aligned capture: colour, depth in metres and the intrinsics."""

    rgb: np.ndarray  # HxWx3 uint8, RGB order
    depth_m: np.ndarray  # HxW float32, metres, 0 = unknown
    intrinsics: CameraIntrinsics
    timestamp_s: float
    frame_number: int = 0
    camera_serial: str = ""

    def __post_init__(self) -> None:
        h, w = self.rgb.shape[:2]
        if self.rgb.ndim != 3 or self.rgb.shape[2] != 3 or self.rgb.dtype != np.uint8:
            raise ValueError("Frame.rgb must be HxWx3 uint8")
        if self.depth_m.shape != (h, w):
            raise ValueError(
                f"Frame.depth_m is {self.depth_m.shape}, expected {(h, w)} (aligned to colour)"
            )
        if (self.intrinsics.width, self.intrinsics.height) != (w, h):
            raise ValueError("Frame.intrinsics do not match the image size")


@dataclass(frozen=True)
class PullAction:
    """A pull in image terms: start pixel, direction and length in pixels."""

    x_px: float
    y_px: float
    theta_rad: float
    distance_px: float
    score: float = float("nan")

    @property
    def end_px(self) -> tuple[float, float]:
        return (
            self.x_px + self.distance_px * float(np.cos(self.theta_rad)),
            self.y_px + self.distance_px * float(np.sin(self.theta_rad)),
        )


# The press force of a pull when nothing configures one (the simulated cell, evaluation, the oracle): enough
# to drag the top layer of cloth without pinching the layers below. A real arm's comes from its cell.toml.
DEFAULT_PRESS_FORCE_N = 3.0


@dataclass(frozen=True)
class PullCommand:
    """A pull in the robot base frame, as an arm executes it.

    ``start_base`` is the point on the table surface where the tip presses;
    ``direction_base`` is a unit vector in the table plane.
    """

    start_base: np.ndarray  # (3,) metres
    direction_base: np.ndarray  # (3,) unit vector, table plane
    distance_m: float
    press_force_n: float


@dataclass
class PullResult:
    """What happened during one pull, whether or not it completed."""

    contact_made: bool
    completed: bool
    distance_slid_m: float
    # Samples during the press and slide: time (s), normal force (N), tip xyz (m).
    time_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    force_n: np.ndarray = field(default_factory=lambda: np.zeros(0))
    tcp_xyz: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    stop_reason: str = ""  # empty when the pull completed as planned

    @property
    def max_force_n(self) -> float:
        return float(self.force_n.max()) if self.force_n.size else 0.0
