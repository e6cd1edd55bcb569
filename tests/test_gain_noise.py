"""bench/gain_noise.py's alignment mode: IoU gains of nudged pulls at the state an alignment trial reaches."""

from __future__ import annotations

import numpy as np
import pytest

from bench.gain_noise import align_state_gains
from policies.align_heuristic import AlignHeuristicPolicy
from policies.registry import make_policy
from trials.record import read_record


@pytest.mark.slow
def test_alignment_gains_are_iou_changes_of_each_pull_and_its_nudges_at_the_state_after_the_model_acted(tmp_path):
    field = make_policy("action_field", task="align")
    gains = align_state_gains(3_000_000, after=1, nudges=1, scale=1.0, field=field,
                              heuristic=AlignHeuristicPolicy(), folder=tmp_path)
    record = read_record(tmp_path / "seed_3000000")
    # The state tried is the one after exactly --after actions, not a plateau's or a target's.
    assert record.end["actions"] == 1 and record.end["stop_reason"] == "1 actions made"
    assert gains is not None and 2 <= len(gains) <= 6  # model top 4 + heuristic top 2, refused ones left out
    g = np.array(gains)
    assert g.shape[1] == 2  # each pull as given, then its nudge
    assert np.all(np.abs(g) < 1.0)
    # IoU with the target, not coverage: from a crumple at IoU ~0.15 some pull changes it, and not all alike.
    assert np.ptp(g) > 0.001
