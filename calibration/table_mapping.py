"""Pixel <-> table-plane mapping through a pinhole camera with a known pose."""

from __future__ import annotations

import numpy as np

from drivers.errors import CalibrationError
from drivers.types import CameraIntrinsics, PullAction, PullCommand


def pixel_to_table(
    u: float, v: float, intrinsics: CameraIntrinsics, T_base_camera: np.ndarray, table_z_m: float = 0.0
) -> np.ndarray:
    """Intersect the ray through pixel (u, v) with the plane z = table_z_m (base frame)."""
    ray_camera = np.array([(u - intrinsics.cx) / intrinsics.fx, (v - intrinsics.cy) / intrinsics.fy, 1.0])
    R, origin = T_base_camera[:3, :3], T_base_camera[:3, 3]
    ray_base = R @ ray_camera
    if abs(ray_base[2]) < 1e-9:
        raise CalibrationError("the camera ray is parallel to the table; check the camera pose")
    s = (table_z_m - origin[2]) / ray_base[2]
    if s <= 0:
        raise CalibrationError("the table is behind the camera; check the camera pose in the calibration")
    return origin + s * ray_base


def table_to_pixel(point_base: np.ndarray, intrinsics: CameraIntrinsics, T_base_camera: np.ndarray) -> np.ndarray:
    T_camera_base = np.linalg.inv(T_base_camera)
    p = T_camera_base[:3, :3] @ np.asarray(point_base, dtype=float) + T_camera_base[:3, 3]
    return np.array([intrinsics.fx * p[0] / p[2] + intrinsics.cx, intrinsics.fy * p[1] / p[2] + intrinsics.cy])


def image_direction_to_table(
    u: float, v: float, theta_rad: float, distance_px: float, intrinsics: CameraIntrinsics,
    T_base_camera: np.ndarray, table_z_m: float = 0.0,
) -> tuple[np.ndarray, np.ndarray, float]:
    """Map an image-space pull to (start, unit direction, distance in metres) on the table."""
    start = pixel_to_table(u, v, intrinsics, T_base_camera, table_z_m)
    end = pixel_to_table(
        u + distance_px * np.cos(theta_rad), v + distance_px * np.sin(theta_rad), intrinsics, T_base_camera, table_z_m
    )
    delta = end - start
    length = float(np.linalg.norm(delta))
    direction = delta / length if length > 0 else np.array([1.0, 0.0, 0.0])
    return start, direction, length


class TableMapper:
    """Turns image-space pulls into base-frame pull commands."""

    def __init__(self, intrinsics: CameraIntrinsics, T_base_camera: np.ndarray, table_z_m: float = 0.0) -> None:
        self.intrinsics = intrinsics
        self.T_base_camera = np.asarray(T_base_camera, dtype=float)
        self.table_z_m = table_z_m

    def to_command(self, action: PullAction, press_force_n: float) -> PullCommand:
        start, direction, distance = image_direction_to_table(
            action.x_px, action.y_px, action.theta_rad, action.distance_px, self.intrinsics, self.T_base_camera, self.table_z_m
        )
        return PullCommand(start, direction, distance, press_force_n)
