"""The box the tip must stay inside, and fitting a slide into it; shared by the real and the simulated arm."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Workspace:
    """Axis-aligned box in the arm's base frame the TCP must stay inside."""

    lo: tuple[float, float, float] = (-0.45, -0.75, -0.01)
    hi: tuple[float, float, float] = (0.45, -0.2, 0.40)

    def contains(self, p: np.ndarray, margin: float = 0.0) -> bool:
        p = np.asarray(p)[:3]
        return bool(np.all(p >= np.array(self.lo) - margin) and np.all(p <= np.array(self.hi) + margin))

    def contains_xy(self, p: np.ndarray) -> bool:
        p = np.asarray(p)[:2]
        return bool(np.all(p >= np.array(self.lo[:2]) - 1e-9) and np.all(p <= np.array(self.hi[:2]) + 1e-9))

    def xy_text(self) -> str:
        return f"x {self.lo[0]:.2f}..{self.hi[0]:.2f} m, y {self.lo[1]:.2f}..{self.hi[1]:.2f} m"


def shortened_note(planned_m: float, fitted_m: float) -> str:
    """What a pull's result says when its slide was cut at the workspace's edge."""
    return f"slide shortened from {planned_m:.3f} m to {fitted_m:.3f} m to stay inside the workspace"


def longest_slide_inside(start_xy: np.ndarray, direction_xy: np.ndarray, distance_m: float,
                         lo_xy: np.ndarray, hi_xy: np.ndarray) -> float:
    """The longest slide from ``start_xy`` along the unit ``direction_xy``, up to ``distance_m``,
    that ends inside the box ``lo_xy..hi_xy``; the caller checks the start."""
    start = np.asarray(start_xy, dtype=float)[:2]
    direction = np.asarray(direction_xy, dtype=float)[:2]
    lo, hi = np.asarray(lo_xy, dtype=float), np.asarray(hi_xy, dtype=float)
    reach = float(distance_m)
    for axis in range(2):
        d = direction[axis]
        if abs(d) > 1e-12:
            bound = hi[axis] if d > 0 else lo[axis]
            reach = min(reach, (bound - start[axis]) / d)
    return max(reach, 0.0)
