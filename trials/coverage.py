"""Coverage from a garment mask: the garment's area seen from above over its flat area."""

from __future__ import annotations

import numpy as np

from drivers.types import CameraIntrinsics


def flat_area_px(area_m2: float, intrinsics: CameraIntrinsics, camera_height_m: float) -> float:
    """Pixels a flat garment of ``area_m2`` covers, seen straight down from ``camera_height_m``.

    For a pinhole camera looking perpendicular at a plane, one pixel covers
    (Z / fx) * (Z / fy) square metres everywhere on it.
    """
    return area_m2 * intrinsics.fx * intrinsics.fy / camera_height_m**2


def mask_area_m2(mask: np.ndarray, depth_m: np.ndarray, intrinsics: CameraIntrinsics) -> float:
    """Metric area of the masked pixels, each weighted by its own depth.

    A fold 4 cm above the table is 3 % closer to a camera at 1.25 m and so
    looks 6 % larger; weighting each pixel by (Z/fx)(Z/fy) removes that.
    Pixels without depth take the median depth of the rest of the mask.
    """
    if not mask.any():
        return 0.0
    z = depth_m[mask].astype(np.float64)
    known = z > 0
    if not known.any():
        raise ValueError("no depth inside the garment mask; use flat_area_px with the camera height instead")
    z[~known] = np.median(z[known])
    return float((z**2).sum() / (intrinsics.fx * intrinsics.fy))


def mask_coverage(mask: np.ndarray, flat_area_m2: float, depth_m: np.ndarray, intrinsics: CameraIntrinsics) -> float:
    return mask_area_m2(mask, depth_m, intrinsics) / flat_area_m2


def mask_coverage_px(mask: np.ndarray, flat_px: float) -> float:
    """Coverage by pixel count alone, for a camera without depth."""
    return float(np.count_nonzero(mask)) / flat_px
