"""bench/ranked_candidates_align.py: the policy that executes the candidate a pull ranker scores highest."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from bench.pull_predictability import FEATURES, TARGET_FEATURES
from bench.ranked_candidates_align import RankedCandidates
from drivers.types import PullAction
from policies.base import PolicyDecision
from policies.geometry import PolicyImageSpec

TOWARD_TARGET = len(FEATURES) + TARGET_FEATURES.index("toward_target")


class _Field:
    def __init__(self) -> None:
        own = PullAction(100.0, 240.0, np.pi, 80.0, 1.0)
        self.decision = PolicyDecision(own, [own])

    def act(self, frame, mask, k=5):
        return self.decision


class _Proposer:
    """Three pulls from one point: away from the target, across, towards it."""

    targets: list = []

    def set_target(self, target_mask):
        self.targets.append(target_mask)

    def proposals(self, frame, mask, decision):
        return [(PullAction(200.0, 240.0, theta, 100.0, 0.0), 0) for theta in (np.pi, np.pi / 2, 0.0)]


class _TowardTarget:
    """A ranker that predicts a pull's gain from how straight it points at the target."""

    def predict(self, features: np.ndarray) -> np.ndarray:
        return features[:, TOWARD_TARGET]


def test_the_model_acts_first_then_the_candidate_the_ranker_scores_highest_is_executed():
    mask = np.zeros((480, 640), bool)
    mask[200:280, 100:300] = True  # the cloth on the left
    target = np.zeros_like(mask)
    target[200:280, 400:600] = True  # its target on the right
    frame = SimpleNamespace(rgb=np.zeros((480, 640, 3), np.uint8))
    field, proposer = _Field(), _Proposer()
    policy = RankedCandidates(field, proposer, _TowardTarget(), PolicyImageSpec(), scale=5.0, after=1)
    policy.set_target(target)
    assert proposer.targets[-1] is target and policy.small_target.shape == (96, 128)
    assert policy.act(frame, mask) is field.decision  # the first action is the model's own
    decision = policy.act(frame, mask)
    assert decision.action.theta_rad == 0.0  # the pull straight at the target
    assert decision.action.score == decision.candidates[0].score > decision.candidates[1].score
    assert [round(c.theta_rad, 3) for c in decision.candidates] == [0.0, round(np.pi / 2, 3), round(np.pi, 3)]


def test_with_until_the_model_picks_again_after_the_ranked_actions():
    mask = np.zeros((480, 640), bool)
    mask[200:280, 100:300] = True
    target = np.zeros_like(mask)
    target[200:280, 400:600] = True
    frame = SimpleNamespace(rgb=np.zeros((480, 640, 3), np.uint8))
    field = _Field()
    policy = RankedCandidates(field, _Proposer(), _TowardTarget(), PolicyImageSpec(), scale=5.0, after=0, until=2)
    policy.set_target(target)
    picks = [policy.act(frame, mask) for _ in range(4)]
    assert [p is field.decision for p in picks] == [False, False, True, True]
    assert picks[0].action.theta_rad == picks[1].action.theta_rad == 0.0
    policy.set_target(target)  # a new trial counts its actions from the start
    assert policy.act(frame, mask) is not field.decision
