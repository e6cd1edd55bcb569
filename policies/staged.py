"""Alignment in two stages: the smoothing field flattens the garment, then the alignment field aims it.

A crumpled garment cannot overlap a flat target well, and on this cell the alignment model smooths less
well than the smoothing model does (docs/alignment.md). This policy runs the smoothing checkpoint while
the garment's area keeps growing (at most 5 pulls), then hands over to the
alignment checkpoint for the rest of the trial. The garment's coverage is measured against the target
mask, which is the flat garment in the camera image.
"""

from __future__ import annotations

import numpy as np

from drivers.errors import PolicyError
from drivers.types import Frame
from policies.base import PolicyDecision
from trials.stopping import StopRule


# At most 5 smoothing pulls, handing over after 2 without spreading: the alignment trial stops when its IoU
# has not risen for 10 actions, and smoothing seldom raises the IoU of a garment lying off its target, so the
# alignment stage must get pulls inside that window (with smoothing's own 10 and 3 the first trial tried,
# seed 1,000,000, stopped at 10 actions with IoU 0.03, all of them smoothing).
SMOOTHING_STAGE = StopRule(max_actions=5, plateau_epsilon=0.01, plateau_actions=2)


class SmoothThenAlignPolicy:
    name = "action_field_staged"

    def __init__(self, smoother, aligner, smoothing_stop: StopRule = SMOOTHING_STAGE) -> None:
        self.smoother = smoother
        self.aligner = aligner
        self.smoothing_stop = smoothing_stop
        self.target_area = 0
        self.areas: list[float] = []  # the garment's area over the target's, one per smoothing decision
        self.smoothing = True

    @property
    def backend(self) -> str:
        return self.aligner.backend

    def set_target(self, target_mask: np.ndarray) -> None:
        """A new trial: its target, and the smoothing stage again."""
        self.target_area = int(np.count_nonzero(target_mask))
        if self.target_area == 0:
            raise PolicyError("the alignment target mask is empty: give a target with the garment in it")
        self.aligner.set_target(target_mask)
        self.areas = []
        self.smoothing = True

    def act(self, frame: Frame, mask: np.ndarray, k: int = 5) -> PolicyDecision:
        if self.target_area == 0:
            raise PolicyError("the staged alignment policy has no target; the trial sets it (set_target)")
        if self.smoothing:
            self.areas.append(np.count_nonzero(mask) / self.target_area)
            # The rule counts actions made: one fewer than the areas seen so far.
            self.smoothing = self.smoothing_stop.reason(self.areas, len(self.areas) - 1) is None
        return (self.smoother if self.smoothing else self.aligner).act(frame, mask, k=k)

    @property
    def stage(self) -> str:
        return "smooth" if self.smoothing else "align"
