"""bench/smooth_then_align.py and bench/align_then_heuristic.py: one policy's first N decisions of a trial, then another's."""

from __future__ import annotations

import numpy as np

from bench.smooth_then_align import SmoothThenAlign
from drivers.types import PullAction
from policies.base import PolicyDecision


class _Fixed:
    """Always the same pull; remembers what it was told."""

    def __init__(self, x_px: float) -> None:
        self.pull = PullAction(x_px, 10.0, 0.0, 50.0, 1.0)
        self.targets: list = []
        self.tables: list = []

    def act(self, frame, mask, k=5):
        return PolicyDecision(self.pull, [self.pull])

    def set_target(self, target_mask):
        self.targets.append(target_mask)

    def set_table(self, T_base_camera, plane):
        self.tables.append(plane)


def test_the_smoothing_policy_decides_first_then_the_alignment_policy_and_a_new_target_starts_over():
    smoothing, alignment = _Fixed(1.0), _Fixed(2.0)
    staged = SmoothThenAlign(smoothing, alignment, smooth_actions=2)
    target = np.ones((4, 4), bool)
    staged.set_target(target)
    staged.set_table(np.eye(4), "plane")
    mask = np.ones((4, 4), bool)
    assert [staged.act(None, mask).action.x_px for _ in range(4)] == [1.0, 1.0, 2.0, 2.0]
    assert alignment.targets == [target] and smoothing.targets == []  # only the alignment model aligns
    assert smoothing.tables == alignment.tables == ["plane"]  # both may read the cloth's height
    staged.set_target(target)  # the next trial
    assert staged.act(None, mask).action.x_px == 1.0


def test_the_hand_over_gives_both_policies_the_target_and_the_second_acts_after_n_decisions():
    from bench.align_trials import HandOver

    model, heuristic = _Fixed(1.0), _Fixed(2.0)
    handed = HandOver(model, heuristic, first_actions=3, name="align_then_heuristic")
    target = np.ones((4, 4), bool)
    handed.set_target(target)
    mask = np.ones((4, 4), bool)
    assert [handed.act(None, mask).action.x_px for _ in range(5)] == [1.0, 1.0, 1.0, 2.0, 2.0]
    assert model.targets == heuristic.targets == [target]  # both align to it
    handed.set_target(target)  # the next trial starts with the model again
    assert handed.act(None, mask).action.x_px == 1.0
    assert [HandOver(model, heuristic, 0, "h").act(None, mask).action.x_px for _ in range(2)] == [2.0, 2.0]
