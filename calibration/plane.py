"""The table plane in the robot base frame, fitted to depth through the calibration."""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from drivers.errors import CalibrationError
from drivers.types import CameraIntrinsics


@dataclass(frozen=True)
class TablePlane:
    """Points p with normal . p = offset_m (base frame); the normal points up, away from the table."""

    normal: tuple[float, float, float] = (0.0, 0.0, 1.0)
    offset_m: float = 0.0
    rms_m: float = 0.0  # fit residual
    inliers: int = 0

    @classmethod
    def horizontal(cls, z_m: float) -> "TablePlane":
        return cls((0.0, 0.0, 1.0), z_m)

    def height_of(self, point_base: np.ndarray) -> float:
        return float(np.dot(self.normal, point_base) - self.offset_m)

    def tilt_deg(self) -> float:
        return float(np.degrees(np.arccos(np.clip(abs(self.normal[2]), 0.0, 1.0))))


def depth_to_points(depth_m: np.ndarray, intrinsics: CameraIntrinsics, T_base_camera: np.ndarray,
                    stride: int = 4) -> np.ndarray:
    """Back-project every ``stride``-th valid depth pixel into the base frame (N, 3)."""
    x, y = (g[::stride, ::stride] for g in _normalised_pixel_grid(intrinsics))
    z = depth_m[::stride, ::stride]
    valid = np.isfinite(z) & (z > 0)
    x, y, z = x[valid], y[valid], z[valid]
    points_camera = np.column_stack([x * z, y * z, z])
    return points_camera @ T_base_camera[:3, :3].T + T_base_camera[:3, 3]


def height_map(depth_m: np.ndarray, intrinsics: CameraIntrinsics, T_base_camera: np.ndarray,
               plane: TablePlane = TablePlane()) -> np.ndarray:
    """(H, W) float32: each pixel's height above the table plane in metres (0 where the depth has a hole).

    What the cloth's layers and folds look like to a camera looking down: the colour image shows them only
    through shading. A pixel's point is depth times its ray, so its height is depth times the ray's rise
    towards the plane's normal plus the camera's own height: one multiply-add a pixel.
    """
    x, y = _normalised_pixel_grid(intrinsics)
    normal = np.asarray(plane.normal, float)
    rise = T_base_camera[:3, :3].T @ normal  # the normal in the camera frame
    per_metre = (rise[0] * x + rise[1] * y + rise[2]).astype(np.float32)
    camera_height = np.float32(normal @ T_base_camera[:3, 3] - plane.offset_m)
    depth = np.asarray(depth_m, np.float32)
    valid = np.isfinite(depth) & (depth > 0)
    return np.where(valid, depth * per_metre + camera_height, np.float32(0.0)).astype(np.float32)


@lru_cache(maxsize=4)
def _normalised_pixel_grid(intrinsics: CameraIntrinsics) -> tuple[np.ndarray, np.ndarray]:
    """Every pixel's ray (x, y, 1) in the camera frame, distortion removed; a camera keeps its intrinsics."""
    v, u = np.mgrid[0 : intrinsics.height, 0 : intrinsics.width]
    if intrinsics.distortion and any(intrinsics.distortion):
        import cv2

        pts = cv2.undistortPoints(np.column_stack([u.ravel(), v.ravel()]).astype(np.float64).reshape(-1, 1, 2),
                                  intrinsics.matrix, np.asarray(intrinsics.distortion)).reshape(-1, 2)
        return pts[:, 0].reshape(u.shape), pts[:, 1].reshape(u.shape)
    return (u - intrinsics.cx) / intrinsics.fx, (v - intrinsics.cy) / intrinsics.fy


def fit_plane(points: np.ndarray, inlier_m: float = 0.005, iterations: int = 200, seed: int = 0) -> TablePlane:
    """RANSAC for the dominant plane, then a least-squares refit on its inliers.

    Whatever else is in view (a garment, the arm) is off the plane and falls out.
    """
    if len(points) < 50:
        raise CalibrationError(f"only {len(points)} depth points to fit the table to; check the depth stream")
    rng = np.random.default_rng(seed)
    best = np.zeros(len(points), dtype=bool)
    for _ in range(iterations):
        a, b, c = points[rng.choice(len(points), 3, replace=False)]
        n = np.cross(b - a, c - a)
        if np.linalg.norm(n) < 1e-9:
            continue
        n /= np.linalg.norm(n)
        inliers = np.abs((points - a) @ n) < inlier_m
        if inliers.sum() > best.sum():
            best = inliers
    if best.sum() < 0.3 * len(points):
        raise CalibrationError(
            f"no plane covers a third of the view ({best.sum()} of {len(points)} points): clear the table and retake"
        )
    inlier_points = points[best]
    centre = inlier_points.mean(axis=0)
    normal = np.linalg.svd(inlier_points - centre)[2][-1]
    if normal[2] < 0:
        normal = -normal
    rms = float(np.sqrt(np.mean(((inlier_points - centre) @ normal) ** 2)))
    return TablePlane(tuple(float(x) for x in normal), float(normal @ centre), rms, int(best.sum()))
