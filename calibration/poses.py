"""Diverse, reachable calibration poses around a start pose that sees the board.

Hand-eye solvers need rotations about several non-parallel axes; pure
translations add nothing to the rotation part. Poses are the start pose
turned about its own TCP point (a yaw about the vertical and a tilt about a
horizontal axis) and shifted a little, so a board held near the TCP stays
in view. Candidates are picked farthest-first, each checked for
reachability before it is kept.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np

from drivers.errors import CalibrationError


@dataclass(frozen=True)
class PoseSpread:
    max_tilt_deg: float = 25.0
    max_yaw_deg: float = 40.0
    max_shift_m: tuple[float, float, float] = (0.10, 0.08, 0.08)
    candidates_per_pose: int = 30


def _rotation_distance_deg(Ra: np.ndarray, Rb: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip((np.trace(Ra.T @ Rb) - 1) / 2, -1, 1))))


def _pose_distance(Ta: np.ndarray, Tb: np.ndarray) -> float:
    # 10 degrees weigh like 5 cm.
    return _rotation_distance_deg(Ta[:3, :3], Tb[:3, :3]) / 10.0 + float(np.linalg.norm(Ta[:3, 3] - Tb[:3, 3])) / 0.05


def candidate_poses(T_start: np.ndarray, count: int, spread: PoseSpread, seed: int) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(count):
        yaw = np.radians(rng.uniform(-spread.max_yaw_deg, spread.max_yaw_deg))
        heading = rng.uniform(0, 2 * np.pi)
        tilt = np.radians(spread.max_tilt_deg) * np.sqrt(rng.uniform(0.1, 1.0))
        R_tilt = cv2.Rodrigues(np.array([np.cos(heading), np.sin(heading), 0.0]) * tilt)[0]
        R_yaw = cv2.Rodrigues(np.array([0.0, 0.0, yaw]))[0]
        T = np.eye(4)
        T[:3, :3] = R_tilt @ R_yaw @ T_start[:3, :3]
        T[:3, 3] = T_start[:3, 3] + rng.uniform(-1, 1, 3) * np.asarray(spread.max_shift_m)
        out.append(T)
    return out


def generate_poses(
    T_start: np.ndarray,
    n: int,
    reachable: Callable[[np.ndarray], bool],
    spread: PoseSpread = PoseSpread(),
    seed: int = 0,
) -> list[np.ndarray]:
    """``n`` reachable poses, the start first, each as far as possible from those already chosen."""
    if not reachable(T_start):
        raise CalibrationError("the start pose is out of reach; move the arm somewhere it can turn around")
    pool = candidate_poses(T_start, n * spread.candidates_per_pose, spread, seed)
    chosen = [np.asarray(T_start, dtype=float)]
    nearest = np.array([_pose_distance(T, chosen[0]) for T in pool])
    while len(chosen) < n and len(pool):
        k = int(np.argmax(nearest))
        candidate = pool.pop(k)
        nearest = np.delete(nearest, k)
        if not reachable(candidate):
            continue
        chosen.append(candidate)
        nearest = np.minimum(nearest, [_pose_distance(T, candidate) for T in pool])
    if len(chosen) < n:
        raise CalibrationError(
            f"only {len(chosen)} of {n} poses around the start are reachable; start nearer the middle of the arm's reach"
        )
    return chosen
