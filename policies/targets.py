"""Target masks for the alignment task: the flat garment in a named pose on the table.

The paper's pose per category: flat, centred on the camera's optical axis,
neck (or waist) pointing to the image's right. ``TargetPose`` names any
other: a centre on the table (base frame, metres) and the direction the
neck points, degrees from the table's +x axis (0: +x, which the simulated
overhead camera shows as the image's right).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import cv2
import numpy as np

from calibration.table_mapping import pixel_to_table, table_to_pixel
from drivers.errors import ConfigError
from drivers.types import CameraIntrinsics

# A target outline must keep this share of the image's size from its border:
# a garment pulled flush against the edge of the view is half out of sight.
VIEW_MARGIN_FRACTION = 0.02


class GarmentOutline(Protocol):
    """What a target needs of a garment: its flat outline in metres, in the garment's frame (neck at +y)."""

    polygon_m: np.ndarray


@dataclass(frozen=True)
class TargetPose:
    x_m: float
    y_m: float
    yaw_deg: float = 0.0
    z_m: float = 0.0  # the table's height there, in the same frame (not a user's choice)

    @classmethod
    def parse(cls, text: str) -> "TargetPose":
        """``X,Y,YAW_DEG`` as on the command line."""
        parts = [p.strip() for p in text.split(",")]
        try:
            values = [float(p) for p in parts]
        except ValueError:
            values = []
        if len(values) != 3 or not np.all(np.isfinite(values)):
            raise ConfigError(f"--target-pose {text!r} is not X,Y,YAW_DEG (metres, metres, degrees), e.g. 0.05,-0.1,30")
        return cls(*values)


def paper_pose(intrinsics: CameraIntrinsics, T_base_camera: np.ndarray, table_z_m: float = 0.0) -> TargetPose:
    """The paper's target: centred where the optical axis meets the table, neck to +x."""
    centre = pixel_to_table(intrinsics.cx, intrinsics.cy, intrinsics, T_base_camera, table_z_m)
    return TargetPose(float(centre[0]), float(centre[1]), 0.0, table_z_m)


def target_outline_table(outline: GarmentOutline, pose: TargetPose = TargetPose(0.0, 0.0, 0.0)) -> np.ndarray:
    """Outline points (N, 3) on the table in ``pose``.

    The garment frame has the neck at +y; a turn of (yaw - 90) degrees puts
    it at ``yaw`` from +x.
    """
    a = np.radians(pose.yaw_deg - 90.0)
    R = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    xy = outline.polygon_m @ R.T + np.array([pose.x_m, pose.y_m])
    return np.column_stack([xy, np.full(len(xy), pose.z_m)])


def target_pixels(outline: GarmentOutline, intrinsics: CameraIntrinsics, T_base_camera: np.ndarray,
                  pose: TargetPose | None = None) -> np.ndarray:
    """The target outline (N, 2) in image pixels; ``pose`` None is the paper's."""
    pose = pose if pose is not None else paper_pose(intrinsics, T_base_camera)
    return np.array([table_to_pixel(p, intrinsics, T_base_camera) for p in target_outline_table(outline, pose)])


def target_mask(outline: GarmentOutline, intrinsics: CameraIntrinsics, T_base_camera: np.ndarray,
                pose: TargetPose | None = None) -> np.ndarray:
    return polygon_mask(target_pixels(outline, intrinsics, T_base_camera, pose), intrinsics.width, intrinsics.height)


def polygon_mask(points_px: np.ndarray, width: int, height: int) -> np.ndarray:
    mask = np.zeros((height, width), np.uint8)
    shift = 4
    cv2.fillPoly(mask, [np.round(points_px * (1 << shift)).astype(np.int32)], 1, lineType=cv2.LINE_8, shift=shift)
    return mask.astype(bool)


def fits_view(points_px: np.ndarray, width: int, height: int) -> np.ndarray:
    """Which outline points keep the view's margin from the image's border."""
    mx, my = VIEW_MARGIN_FRACTION * width, VIEW_MARGIN_FRACTION * height
    return (points_px[:, 0] >= mx) & (points_px[:, 0] <= width - 1 - mx) & \
           (points_px[:, 1] >= my) & (points_px[:, 1] <= height - 1 - my)


def random_fitting_pose(outline: GarmentOutline, intrinsics: CameraIntrinsics, T_base_camera: np.ndarray,
                        rng: np.random.Generator, tries: int = 50) -> TargetPose:
    """A random target pose the whole outline fits in the view at: a uniform turn, then a uniform shift
    among the centres that keep the turned outline in view (the paper's pose when no turn fits)."""
    centre = paper_pose(intrinsics, T_base_camera)
    centre_px = np.array([intrinsics.cx, intrinsics.cy])
    mx, my = VIEW_MARGIN_FRACTION * intrinsics.width, VIEW_MARGIN_FRACTION * intrinsics.height
    for _ in range(tries):
        yaw = float(rng.uniform(-180.0, 180.0))
        pts = target_pixels(outline, intrinsics, T_base_camera, TargetPose(centre.x_m, centre.y_m, yaw, centre.z_m))
        lo = np.array([mx, my]) - pts.min(axis=0)
        hi = np.array([intrinsics.width - 1 - mx, intrinsics.height - 1 - my]) - pts.max(axis=0)
        if np.any(lo > hi):
            continue
        shifted = centre_px + rng.uniform(lo, hi)
        xy = pixel_to_table(float(shifted[0]), float(shifted[1]), intrinsics, T_base_camera, centre.z_m)
        pose = TargetPose(float(xy[0]), float(xy[1]), yaw, centre.z_m)
        if fits_view(target_pixels(outline, intrinsics, T_base_camera, pose), intrinsics.width, intrinsics.height).all():
            return pose
    return centre


def check_pose_fits(outline: GarmentOutline, intrinsics: CameraIntrinsics, T_base_camera: np.ndarray,
                    pose: TargetPose) -> None:
    """Refuse a target the garment cannot be pulled into: any part of it outside the camera's view."""
    outside = ~fits_view(target_pixels(outline, intrinsics, T_base_camera, pose), intrinsics.width, intrinsics.height)
    if outside.any():
        centre = paper_pose(intrinsics, T_base_camera)
        raise ConfigError(
            f"the target pose ({pose.x_m:.3f} m, {pose.y_m:.3f} m, {pose.yaw_deg:.0f} deg) puts "
            f"{outside.mean():.0%} of the garment's outline outside the camera's view; the view's centre on the "
            f"table is ({centre.x_m:.3f}, {centre.y_m:.3f}) m: choose a pose nearer it or turn the garment")


def load_target_mask(path, width: int, height: int, flat_area_px: float | None = None):
    """A user's target mask (PNG or NPY): the camera's size, binary, not empty, about the garment's flat area."""
    from pathlib import Path

    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"--target-mask {path} does not exist; give a PNG of the camera's size ({width}x{height})")
    if path.suffix.lower() == ".npy":
        try:
            image = np.load(path, allow_pickle=False)
        except (OSError, ValueError) as exc:
            raise ConfigError(f"--target-mask {path} could not be read as a NumPy array: {exc}") from None
    else:
        image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if image is None:
            raise ConfigError(f"--target-mask {path} could not be read as an image; give a PNG")
    if image.ndim == 3:
        if not all(np.array_equal(image[..., 0], image[..., c]) for c in range(1, min(image.shape[2], 3))):
            raise ConfigError(f"--target-mask {path} is a colour image; give a one-channel binary mask (0 and 255)")
        image = image[..., 0]
    if image.shape != (height, width):
        raise ConfigError(f"--target-mask {path} is {image.shape[1]}x{image.shape[0]}, the camera's image is "
                          f"{width}x{height}: give a mask of the camera's size")
    values = np.unique(image)
    if len(values) > 2 or not set(values.tolist()) <= {0, 1, 255, True, False}:
        raise ConfigError(f"--target-mask {path} is not binary (it holds {len(values)} values); give 0 for the table "
                          "and 255 (or 1) for the garment")
    mask = image > 0
    if not mask.any():
        raise ConfigError(f"--target-mask {path} is empty: no garment pixel to align to")
    if flat_area_px is not None:
        ratio = mask.sum() / flat_area_px
        if not 0.5 <= ratio <= 1.5:
            raise ConfigError(f"--target-mask {path} covers {ratio:.0%} of the garment's flat area in the image; "
                              "a garment cannot fill it (give a mask of this garment laid flat, 50-150 % of its area)")
    return mask


def iou(a: np.ndarray, b: np.ndarray) -> float:
    union = np.count_nonzero(a | b)
    return float(np.count_nonzero(a & b)) / union if union else 0.0
