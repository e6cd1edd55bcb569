"""Alignment baselines that need no training: pull what lies outside the target into it.

``AlignHeuristicPolicy``: the garment pixel farthest outside the target is
pulled onto the nearest part of the target that no cloth covers yet, a
little past it. Once nothing sticks out, the target pixel farthest from the
garment is filled instead: the nearest garment pixel is pulled onto it. Work is done at a quarter of
the camera's resolution (a decision costs a few milliseconds).
"""

from __future__ import annotations

import time

import cv2
import numpy as np

from drivers.errors import PolicyError
from drivers.types import Frame, PullAction
from policies.base import ActionField, PolicyDecision, actions_from_field
from policies.heuristic import RandomPolicy

WORK_SCALE = 4  # camera pixels per working pixel


def nearest_zero(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For every pixel: the distance to, and the (row, col) of, the nearest pixel where ``mask`` is False."""
    src = mask.astype(np.uint8)  # distanceTransform measures to the zero pixels
    dist, labels = cv2.distanceTransformWithLabels(src, cv2.DIST_L2, cv2.DIST_MASK_PRECISE, labelType=cv2.DIST_LABEL_PIXEL)
    # DIST_LABEL_PIXEL numbers the zero pixels 1, 2, ... in row-major order.
    zeros = np.argwhere(src == 0)
    if len(zeros) == 0:
        raise PolicyError("the target covers the whole image: nothing lies outside it")
    nearest = zeros[np.clip(labels - 1, 0, len(zeros) - 1)]
    return dist, nearest[..., 0], nearest[..., 1]


class AlignHeuristicPolicy:
    name = "heuristic"

    def __init__(self, overshoot_px: float = 12.0, max_distance_px: float = 150.0, inset_px: float = 8.0) -> None:
        self.overshoot_px = overshoot_px  # past the target's edge, so the dragged cloth ends inside it
        self.max_distance_px = max_distance_px
        self.inset_px = inset_px  # starts this far inside the garment's outline, so the tip lands on fabric
        self.target: np.ndarray | None = None

    def set_target(self, target_mask: np.ndarray) -> None:
        if not target_mask.any():
            raise PolicyError("the target mask is empty: nothing to align to")
        self.target = target_mask.astype(bool)

    def act(self, frame: Frame, mask: np.ndarray, k: int = 5) -> PolicyDecision:
        t0 = time.perf_counter()
        if self.target is None:
            raise PolicyError("the alignment heuristic has no target; the trial sets it (set_target)")
        if not mask.any():
            raise PolicyError("the garment mask is empty: no garment in view, nothing to pull")
        h, w = mask.shape
        s = WORK_SCALE
        small = (w // s, h // s)
        garment = cv2.resize(mask.astype(np.uint8), small, interpolation=cv2.INTER_NEAREST).astype(bool)
        target = cv2.resize(self.target.astype(np.uint8), small, interpolation=cv2.INTER_NEAREST).astype(bool)
        inner = cv2.distanceTransform(garment.astype(np.uint8), cv2.DIST_L2, 5) * s
        starts = garment & (inner >= self.inset_px)
        if not starts.any():
            starts = garment
        # Outside the target: how far, and the nearest target pixel still bare (any target pixel once none is).
        out_dist, _, _ = nearest_zero(~target)
        bare = target & ~garment
        _, ty, tx = nearest_zero(~bare if bare.any() else ~target)
        outside = starts & (out_dist * s > self.overshoot_px / 2)
        rows, cols = np.mgrid[0 : small[1], 0 : small[0]]
        if outside.any():
            goal_y, goal_x, score = ty, tx, np.where(outside, out_dist, -1.0)
            # Aim past the edge, along the same line.
            extra = self.overshoot_px / s
        else:
            # Nothing sticks out: the target pixel farthest from the garment, filled by the nearest garment pixel.
            missing_dist, _, _ = nearest_zero(~garment)
            missing = target & ~garment
            if not missing.any():
                missing = target
            far = np.unravel_index(np.argmax(np.where(missing, missing_dist, -1.0)), missing.shape)
            goal_y = np.full_like(rows, far[0])
            goal_x = np.full_like(cols, far[1])
            # Garment pixels nearest that hole score highest.
            score = np.where(starts, -np.hypot(rows - far[0], cols - far[1]), -np.inf)
            score = np.where(starts, score - score[starts].min() + 1.0, -1.0)
            extra = 0.0
        dy, dx = (goal_y - rows).astype(np.float32), (goal_x - cols).astype(np.float32)
        length = np.hypot(dx, dy) * s + extra * s
        theta = np.arctan2(dy, dx).astype(np.float32)
        distance = np.clip(length, 5.0, self.max_distance_px).astype(np.float32)
        up = (w, h)
        fld = ActionField(
            cv2.resize(score.astype(np.float32), up, interpolation=cv2.INTER_NEAREST),
            cv2.resize(theta, up, interpolation=cv2.INTER_NEAREST),
            cv2.resize(distance, up, interpolation=cv2.INTER_NEAREST),
        )
        chosen = cv2.resize(np.where(outside.any(), outside, starts).astype(np.uint8), up,
                            interpolation=cv2.INTER_NEAREST).astype(bool) & mask
        if not chosen.any():
            chosen = mask
        candidates = actions_from_field(fld, chosen, k, min_separation_px=max(3.0, w / 40))
        return PolicyDecision(candidates[0], candidates, fld, time.perf_counter() - t0)


class AlignRandomPolicy(RandomPolicy):
    """Random pulls; the target does not change them."""

    def set_target(self, target_mask: np.ndarray) -> None:
        self.target = target_mask
