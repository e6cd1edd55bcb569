"""Garment segmentation for real images (OpenCV).

Cues: colour difference from a background model of the empty table
(captured once and saved with the cell's config) in Lab space, and height
above the table from depth. Then morphology, the largest component, and
its small holes filled (large ones are table seen through the garment).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from drivers.errors import ConfigError, RobotAppError
from drivers.types import Frame


class SegmentationError(RobotAppError):
    """No garment could be found in the image."""


@dataclass(frozen=True)
class Background:
    """The empty table as the camera sees it."""

    rgb: np.ndarray
    depth_m: np.ndarray

    def save(self, path: Path) -> None:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(path, rgb=self.rgb, depth_m=self.depth_m)

    @classmethod
    def load(cls, path: Path) -> "Background":
        try:
            with np.load(Path(path)) as data:
                return cls(data["rgb"], data["depth_m"])
        except FileNotFoundError:
            raise ConfigError(
                f"background {path} does not exist; capture the empty table with `robot-app camera background`"
            ) from None
        except (OSError, KeyError, ValueError) as exc:
            raise ConfigError(f"background {path} is unreadable ({exc}); capture it again") from None

    @classmethod
    def from_frame(cls, frame: Frame) -> "Background":
        return cls(frame.rgb.copy(), frame.depth_m.copy())


@dataclass(frozen=True)
class SegmentationConfig:
    colour_threshold: float = 18.0  # Lab distance (about 2x a just-visible difference)
    height_threshold_m: float = 0.004  # a single layer of fabric is 1-3 mm
    open_px: int = 3
    close_px: int = 7
    min_area_fraction: float = 0.002
    # Holes smaller than this fraction of the garment are pixels the colour
    # and height tests missed on it and are filled; larger ones are table
    # showing through (a gap between trouser legs that a fold closed over).
    max_hole_fraction: float = 0.01


@dataclass(frozen=True)
class Segmentation:
    mask: np.ndarray
    touches_border: bool
    area_px: int


def segment(frame: Frame, background: Background, config: SegmentationConfig = SegmentationConfig()) -> Segmentation:
    if background.rgb.shape != frame.rgb.shape:
        raise ConfigError(
            f"the background is {background.rgb.shape[1]}x{background.rgb.shape[0]} but the camera gives "
            f"{frame.rgb.shape[1]}x{frame.rgb.shape[0]}; capture the background again at this resolution"
        )
    lab = cv2.cvtColor(frame.rgb, cv2.COLOR_RGB2LAB).astype(np.float32)
    lab_bg = cv2.cvtColor(background.rgb, cv2.COLOR_RGB2LAB).astype(np.float32)
    colour = np.linalg.norm(lab - lab_bg, axis=2) > config.colour_threshold
    valid = (frame.depth_m > 0) & (background.depth_m > 0)
    height = np.zeros(frame.depth_m.shape, bool)
    height[valid] = (background.depth_m[valid] - frame.depth_m[valid]) > config.height_threshold_m
    raw = (colour | height).astype(np.uint8)
    raw = cv2.morphologyEx(raw, cv2.MORPH_OPEN, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (config.open_px,) * 2))
    raw = cv2.morphologyEx(raw, cv2.MORPH_CLOSE, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (config.close_px,) * 2))
    n, labels, stats, _ = cv2.connectedComponentsWithStats(raw, connectivity=8)
    min_area = config.min_area_fraction * raw.size
    if n <= 1 or stats[1:, cv2.CC_STAT_AREA].max() < min_area:
        raise SegmentationError(
            "no garment in view: nothing differs from the empty-table background; "
            "check the garment is on the table and the background was captured without it"
        )
    largest = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    mask_b = _fill_small_holes(labels == largest, config.max_hole_fraction)
    touches = bool(mask_b[0].any() or mask_b[-1].any() or mask_b[:, 0].any() or mask_b[:, -1].any())
    return Segmentation(mask_b, touches, int(mask_b.sum()))


def _fill_small_holes(mask: np.ndarray, max_hole_fraction: float) -> np.ndarray:
    """The mask with its enclosed holes of under ``max_hole_fraction`` of its area filled."""
    # Padded with background so that all the table outside the garment is one component.
    background = np.pad(~mask, 1, constant_values=True).astype(np.uint8)
    _, labels, stats, _ = cv2.connectedComponentsWithStats(background, connectivity=4)
    outside = labels[0, 0]
    small = stats[:, cv2.CC_STAT_AREA] < max_hole_fraction * mask.sum()
    small[[0, outside]] = False  # label 0 is the garment itself
    return mask | small[labels[1:-1, 1:-1]]
