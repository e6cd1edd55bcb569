"""Target masks for the alignment task: the flat garment in a fixed pose.

The pose per category, as the paper defines it: flat, centred on the
camera's optical axis, neck (or waist) pointing to the image's right.
"""

from __future__ import annotations

import cv2
import numpy as np

from calibration.table_mapping import table_to_pixel
from typing import Protocol

from drivers.types import CameraIntrinsics


class GarmentOutline(Protocol):
    """What a target needs of a garment: its flat outline in metres, in the garment's frame."""

    polygon_m: np.ndarray


def target_outline_table(outline: GarmentOutline) -> np.ndarray:
    """Outline points (N, 3) on the table in the target pose.

    The garment frame has the neck at +y; a -90 degree turn puts it at +x,
    which the overhead camera shows as the image's right.
    """
    R = np.array([[0.0, 1.0], [-1.0, 0.0]])
    xy = outline.polygon_m @ R.T
    return np.column_stack([xy, np.zeros(len(xy))])


def target_mask(outline: GarmentOutline, intrinsics: CameraIntrinsics, T_base_camera: np.ndarray) -> np.ndarray:
    pts = np.array([table_to_pixel(p, intrinsics, T_base_camera) for p in target_outline_table(outline)])
    mask = np.zeros((intrinsics.height, intrinsics.width), np.uint8)
    shift = 4
    cv2.fillPoly(mask, [np.round(pts * (1 << shift)).astype(np.int32)], 1, lineType=cv2.LINE_8, shift=shift)
    return mask.astype(bool)


def iou(a: np.ndarray, b: np.ndarray) -> float:
    union = np.count_nonzero(a | b)
    return float(np.count_nonzero(a & b)) / union if union else 0.0
