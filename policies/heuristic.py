"""Baselines that need no training: an edge-pulling heuristic and random pulls."""

from __future__ import annotations

import time

import cv2
import numpy as np

from drivers.errors import PolicyError
from drivers.types import Frame, PullAction
from policies.base import ActionField, PolicyDecision, actions_from_field, check_length_scale


def _require_garment(mask: np.ndarray) -> None:
    if not mask.any():
        raise PolicyError("the garment mask is empty: no garment in view, nothing to pull")


class HeuristicPolicy:
    """Pull the garment's outline outwards where it is most drawn in.

    Every garment pixel near the outline is a candidate; it pulls away from
    the mask's centroid, and scores higher the closer it lies to the
    centroid relative to the mask's extent in that direction (a sleeve
    folded back onto the body sits close in).
    """

    name = "heuristic"

    def __init__(self, inset_px_per_100: float = 1.5, distance_fraction: float = 0.35, max_distance_px: float = 150.0,
                 length_scale: float = 1.0) -> None:
        self.length_scale = check_length_scale(length_scale)
        self.inset_px_per_100 = inset_px_per_100
        self.distance_fraction = distance_fraction
        self.max_distance_px = max_distance_px

    def act(self, frame: Frame, mask: np.ndarray, k: int = 5) -> PolicyDecision:
        t0 = time.perf_counter()
        _require_garment(mask)
        h, w = mask.shape
        ys, xs = np.nonzero(mask)
        cy, cx = ys.mean(), xs.mean()
        # Start a little inside the outline so the tip lands on fabric.
        inset = max(2, int(round(self.inset_px_per_100 * w / 100)))
        inner = cv2.distanceTransform(mask.astype(np.uint8), cv2.DIST_L2, 5)
        band = (inner >= inset) & (inner <= 2 * inset)
        if not band.any():
            band = mask
        rows, cols = np.mgrid[0:h, 0:w]
        dx, dy = cols - cx, rows - cy
        r = np.hypot(dx, dy)
        theta = np.arctan2(dy, dx)
        # Extent of the mask in each direction: the farthest garment pixel
        # within a 10 degree sector.
        bins = ((theta[mask] + np.pi) / (2 * np.pi) * 36).astype(int) % 36
        extent = np.zeros(36)
        np.maximum.at(extent, bins, r[mask])
        sector = ((theta + np.pi) / (2 * np.pi) * 36).astype(int) % 36
        reach = extent.max()
        # Most drawn in: this direction reaches much less far than the widest one.
        score = np.where(band, (reach - extent[sector]) / max(reach, 1.0), -1.0).astype(np.float32)
        equivalent_radius = np.sqrt(mask.sum() / np.pi)
        distance = np.clip((self.distance_fraction * equivalent_radius + (reach - extent[sector]) * 0.5) * self.length_scale,
                           5.0, self.max_distance_px * self.length_scale)
        fld = ActionField(score, theta.astype(np.float32), distance.astype(np.float32))
        # Alternatives a few percent of the image apart, so that when the best
        # is refused (e.g. outside the arm's workspace) the next lies elsewhere.
        candidates = actions_from_field(fld, band & mask, k, min_separation_px=max(3.0, w / 40))
        return PolicyDecision(candidates[0], candidates, fld, time.perf_counter() - t0)


class RandomPolicy:
    """A random garment pixel, a uniform direction and a uniform length."""

    name = "random"

    def __init__(self, seed: int = 0, distance_range_px: tuple[float, float] = (12.5, 150.0)) -> None:
        self.rng = np.random.default_rng(seed)
        self.distance_range_px = distance_range_px

    def act(self, frame: Frame, mask: np.ndarray, k: int = 5) -> PolicyDecision:
        t0 = time.perf_counter()
        _require_garment(mask)
        ys, xs = np.nonzero(mask)
        picks = self.rng.integers(len(xs), size=k)
        candidates = [
            PullAction(
                float(xs[i]), float(ys[i]), float(self.rng.uniform(-np.pi, np.pi)),
                float(self.rng.uniform(*self.distance_range_px)), score=float(k - j),
            )
            for j, i in enumerate(picks)
        ]
        return PolicyDecision(candidates[0], candidates, None, time.perf_counter() - t0)
