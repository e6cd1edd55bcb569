"""Garment segmentation for real images (OpenCV).

Cues: colour difference from a background model of the empty table
(captured once and saved with the cell's config) in Lab space, and height
above the table from depth. Then morphology, the largest component, and
its small holes filled (large ones are table seen through the garment).

A stereo camera's depth errs by millimetres, more than a layer of fabric
stands up; the background keeps how much each pixel's depth varied over
its captures, and the height cue asks for a few times that where it
exceeds the fixed threshold, so that noise does not grow the mask onto
the table (bench/depth_noise.py).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import cv2
import numpy as np

from drivers.errors import ConfigError, RobotAppError
from drivers.types import Frame


# Empty-table captures a background is made of where the depth errs (`robot-app camera background`, the noisy
# simulated camera): enough for each pixel's median and spread.
BACKGROUND_CAPTURES = 15
# The spread pooled over this window (pixels): 15 captures estimate one pixel's roughly.
SPREAD_POOL_PX = 15


class SegmentationError(RobotAppError):
    """No garment could be found in the image."""


@dataclass(frozen=True)
class Background:
    """The empty table as the camera sees it."""

    rgb: np.ndarray
    depth_m: np.ndarray
    # How much each pixel's depth varied over the captures (metres, standard deviation); None for one capture.
    depth_spread_m: np.ndarray | None = None

    def save(self, path: Path) -> None:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        spread = {} if self.depth_spread_m is None else {"depth_spread_m": self.depth_spread_m}
        np.savez_compressed(path, rgb=self.rgb, depth_m=self.depth_m, **spread)

    @classmethod
    def load(cls, path: Path) -> "Background":
        try:
            with np.load(Path(path)) as data:
                spread = data["depth_spread_m"] if "depth_spread_m" in data.files else None  # older files have none
                if spread is not None and spread.shape != data["depth_m"].shape:
                    raise ValueError(f"its depth spread is {spread.shape}, its depth {data['depth_m'].shape}")
                return cls(data["rgb"], data["depth_m"], spread)
        except FileNotFoundError:
            raise ConfigError(
                f"background {path} does not exist; capture the empty table with `robot-app camera background`"
            ) from None
        except (OSError, KeyError, ValueError) as exc:
            raise ConfigError(f"background {path} is unreadable ({exc}); capture it again") from None

    @classmethod
    def from_frame(cls, frame: Frame) -> "Background":
        return cls(frame.rgb.copy(), frame.depth_m.copy())

    @classmethod
    def from_frames(cls, frames: list[Frame]) -> "Background":
        """The median of several captures, and each pixel's depth spread over them (holes, depth 0, ignored)."""
        if len(frames) < 2:
            return cls.from_frame(frames[0])
        rgb = np.median(np.stack([f.rgb for f in frames]), axis=0).astype(np.uint8)
        depths = np.stack([f.depth_m for f in frames]).astype(np.float32)
        depths[depths == 0] = np.nan
        with np.errstate(all="ignore"), warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # a pixel with no depth in any capture
            depth = np.nan_to_num(np.nanmedian(depths, axis=0), nan=0.0).astype(np.float32)
            spread = np.nan_to_num(np.nanstd(depths, axis=0), nan=0.0).astype(np.float32)
        return cls(rgb, depth, spread)

    @cached_property
    def pooled_depth_spread_m(self) -> np.ndarray | None:
        """The depth spread pooled over neighbours, once per background rather than every frame."""
        if self.depth_spread_m is None:
            return None
        return cv2.blur(self.depth_spread_m, (SPREAD_POOL_PX, SPREAD_POOL_PX))

    @cached_property
    def lab(self) -> np.ndarray:
        """The table in 8-bit Lab, converted once rather than every frame."""
        return cv2.cvtColor(self.rgb, cv2.COLOR_RGB2LAB)


@dataclass(frozen=True)
class SegmentationConfig:
    colour_threshold: float = 18.0  # Lab distance (about 2x a just-visible difference)
    height_threshold_m: float = 0.004  # a single layer of fabric is 1-3 mm
    # Where the background's depth varied more, a pixel must stand this many of its spreads above the table.
    noise_sigmas: float = 3.5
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
    colour = differs_in_colour(frame.rgb, background, config.colour_threshold)
    valid = (frame.depth_m > 0) & (background.depth_m > 0)
    height = valid & ((background.depth_m - frame.depth_m) > height_threshold(background, config))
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


def height_threshold(background: Background, config: SegmentationConfig) -> float | np.ndarray:
    """The fixed threshold, or per pixel ``noise_sigmas`` times the table's depth spread where that is more."""
    pooled = background.pooled_depth_spread_m
    if pooled is None:
        return config.height_threshold_m
    return np.maximum(config.height_threshold_m, config.noise_sigmas * pooled)


def differs_in_colour(rgb: np.ndarray, background: Background, threshold: float) -> np.ndarray:
    """Pixels farther than ``threshold`` from the table's colour in 8-bit Lab."""
    # The squared distance above the threshold's square: the 8-bit channels' squares and their sum are exact
    # in float32, so the test is the distance's, and OpenCV does it in one pass each.
    diff = cv2.absdiff(cv2.cvtColor(rgb, cv2.COLOR_RGB2LAB), background.lab).astype(np.float32)
    return cv2.transform(cv2.multiply(diff, diff), np.ones((1, 3), np.float32)) > threshold**2


def _fill_small_holes(mask: np.ndarray, max_hole_fraction: float) -> np.ndarray:
    """The mask with its enclosed holes of under ``max_hole_fraction`` of its area filled."""
    # Padded with background, so that a flood from the corner reaches all the table outside the garment;
    # what it does not reach of the background is holes (4-connected, as the flood spreads).
    background = np.pad(~mask, 1, constant_values=True).astype(np.uint8)
    cv2.floodFill(background, None, (0, 0), 0, flags=4)
    holes = background[1:-1, 1:-1]
    _, labels, stats, _ = cv2.connectedComponentsWithStats(holes, connectivity=4)
    filled = mask | holes.astype(bool)
    # Large holes are few (table seen through the garment): each is put back as it was.
    for large in np.flatnonzero(stats[1:, cv2.CC_STAT_AREA] >= max_hole_fraction * mask.sum()) + 1:
        filled &= labels != large
    return filled
