"""Pixel <-> table-plane mapping through a pinhole camera with a known pose."""

from __future__ import annotations

import numpy as np

from calibration.plane import TablePlane
from drivers.errors import CalibrationError
from drivers.types import CameraIntrinsics, PullAction, PullCommand


def _has_distortion(intrinsics: CameraIntrinsics) -> bool:
    return any(abs(k) > 0 for k in intrinsics.distortion)


def pixel_ray(u: float, v: float, intrinsics: CameraIntrinsics) -> np.ndarray:
    """Direction (camera frame, z = 1) of the ray through pixel (u, v), distortion removed."""
    if _has_distortion(intrinsics):
        import cv2

        x, y = cv2.undistortPoints(np.array([[[u, v]]], dtype=np.float64), intrinsics.matrix,
                                   np.asarray(intrinsics.distortion, dtype=np.float64)).ravel()
        return np.array([x, y, 1.0])
    return np.array([(u - intrinsics.cx) / intrinsics.fx, (v - intrinsics.cy) / intrinsics.fy, 1.0])


def pixel_to_plane(u: float, v: float, intrinsics: CameraIntrinsics, T_base_camera: np.ndarray,
                   plane: TablePlane) -> np.ndarray:
    """Intersect the ray through pixel (u, v) with a plane given in the base frame."""
    R, origin = T_base_camera[:3, :3], T_base_camera[:3, 3]
    ray_base = R @ pixel_ray(u, v, intrinsics)
    normal = np.asarray(plane.normal, dtype=float)
    along = float(normal @ ray_base)
    if abs(along) < 1e-9:
        raise CalibrationError("the camera ray is parallel to the table; check the camera pose")
    s = (plane.offset_m - normal @ origin) / along
    if s <= 0:
        raise CalibrationError("the table is behind the camera; check the camera pose in the calibration")
    return origin + s * ray_base


def pixel_to_table(
    u: float, v: float, intrinsics: CameraIntrinsics, T_base_camera: np.ndarray, table_z_m: float = 0.0
) -> np.ndarray:
    """Intersect the ray through pixel (u, v) with the plane z = table_z_m (base frame)."""
    return pixel_to_plane(u, v, intrinsics, T_base_camera, TablePlane.horizontal(table_z_m))


def table_to_pixel(point_base: np.ndarray, intrinsics: CameraIntrinsics, T_base_camera: np.ndarray) -> np.ndarray:
    T_camera_base = np.linalg.inv(T_base_camera)
    p = T_camera_base[:3, :3] @ np.asarray(point_base, dtype=float) + T_camera_base[:3, 3]
    if _has_distortion(intrinsics):
        import cv2

        pixel, _ = cv2.projectPoints(p.reshape(1, 3), np.zeros(3), np.zeros(3), intrinsics.matrix,
                                     np.asarray(intrinsics.distortion, dtype=np.float64))
        return pixel.ravel()
    return np.array([intrinsics.fx * p[0] / p[2] + intrinsics.cx, intrinsics.fy * p[1] / p[2] + intrinsics.cy])


def image_direction_to_table(
    u: float, v: float, theta_rad: float, distance_px: float, intrinsics: CameraIntrinsics,
    T_base_camera: np.ndarray, table_z_m: float = 0.0, plane: TablePlane | None = None,
) -> tuple[np.ndarray, np.ndarray, float]:
    """Map an image-space pull to (start, unit direction, distance in metres) on the table."""
    plane = plane or TablePlane.horizontal(table_z_m)
    start = pixel_to_plane(u, v, intrinsics, T_base_camera, plane)
    end = pixel_to_plane(
        u + distance_px * np.cos(theta_rad), v + distance_px * np.sin(theta_rad), intrinsics, T_base_camera, plane
    )
    delta = end - start
    length = float(np.linalg.norm(delta))
    direction = delta / length if length > 0 else np.array([1.0, 0.0, 0.0])
    return start, direction, length


class TableMapper:
    """Turns image-space pulls into base-frame pull commands."""

    def __init__(self, intrinsics: CameraIntrinsics, T_base_camera: np.ndarray, table_z_m: float = 0.0,
                 plane: TablePlane | None = None) -> None:
        self.intrinsics = intrinsics
        self.T_base_camera = np.asarray(T_base_camera, dtype=float)
        self.plane = plane or TablePlane.horizontal(table_z_m)

    def pixel_to_table(self, u: float, v: float) -> np.ndarray:
        return pixel_to_plane(u, v, self.intrinsics, self.T_base_camera, self.plane)

    def to_command(self, action: PullAction, press_force_n: float) -> PullCommand:
        start, direction, distance = image_direction_to_table(
            action.x_px, action.y_px, action.theta_rad, action.distance_px, self.intrinsics, self.T_base_camera,
            plane=self.plane,
        )
        return PullCommand(start, direction, distance, press_force_n)
