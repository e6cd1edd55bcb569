"""bench/proposer_picks.py: each policy's first pull against the other's, paired by state."""

from __future__ import annotations

import numpy as np
import pytest

from bench.proposer_picks import report
from policies.store import PROPOSERS, DataStore, SceneRecord

FIELD, HEURISTIC, UNIFORM = (PROPOSERS.index(n) for n in ("action_field", "heuristic", "random"))


def _store(path, states: list[tuple[int, list[tuple[int, float]]]]) -> None:
    store = DataStore.create_or_open(path, 96, 128, {"generation": {"checkpoint_sha256": "0123"}})
    mask = np.zeros((96, 128), bool)
    mask[30:70, 40:90] = True
    for seed, (step, pulls) in enumerate(states):
        n = len(pulls)
        store.append_scene(SceneRecord(np.zeros((96, 128, 3), np.uint8), mask, seed, 0, 0, 0.5, 0.1, {
            "action": np.tile([60.0, 50.0, 0.0, 10.0], (n, 1)), "coverage_delta": np.array([g for _, g in pulls]),
            "iou_delta": np.zeros(n), "slid_m": np.full(n, 0.1), "contact": np.ones(n, bool),
            "proposer": np.array([p for p, _ in pulls])}, step=step))


def test_the_picks_are_each_policys_first_pull_paired_by_state(tmp_path) -> None:
    _store(tmp_path / "s", [
        (0, [(FIELD, 0.05), (FIELD, 0.20), (HEURISTIC, 0.01), (HEURISTIC, 0.30), (UNIFORM, -0.02)]),
        (2, [(FIELD, 0.03), (HEURISTIC, 0.04), (UNIFORM, 0.00)]),
        (5, [(FIELD, 0.02), (HEURISTIC, 0.00)]),
        (5, [(UNIFORM, 0.09)]),  # neither policy's pull: not a pair
    ])
    text = "\n".join(report(tmp_path / "s", "coverage_delta"))
    assert "3 states with both policies' pulls" in text and "checkpoint 0123" in text
    # Firsts: field 0.05, 0.03, 0.02; heuristic 0.01, 0.04, 0.00; differences +0.04, -0.01, +0.02.
    diff = np.array([0.04, -0.01, 0.02])
    assert f"| 3 | 0-9 | +0.0333 ± {np.std([0.05, 0.03, 0.02], ddof=1) / np.sqrt(3):.4f} |" in text
    assert f"+{diff.mean():.4f} ± {diff.std(ddof=1) / np.sqrt(3):.4f} |" in text
    assert "| 3 | a fresh crumple | +0.0333" in text  # every state here has rollout "none"
    assert "action_field  1: +0.0333" in text  # rank 2 has one pull: no standard error, not shown
    assert "the state's best of all its pulls +0.1200" in text  # (0.30 + 0.04 + 0.02) / 3


def test_a_label_the_store_lacks_is_refused(tmp_path) -> None:
    _store(tmp_path / "s", [(0, [(FIELD, 0.05), (HEURISTIC, 0.01)])])
    with pytest.raises(SystemExit, match="no 'view_coverage_delta' label"):
        report(tmp_path / "s", "view_coverage_delta")


def test_an_alignment_stores_later_states_get_bands_of_their_own(tmp_path) -> None:
    _store(tmp_path / "s", [
        (0, [(FIELD, 0.05), (HEURISTIC, 0.01), (UNIFORM, 0.00)]),
        (12, [(FIELD, -0.02), (HEURISTIC, 0.00)]),
        (14, [(FIELD, -0.04), (HEURISTIC, 0.00)]),
        (25, [(FIELD, -0.01), (HEURISTIC, 0.01)]),
        (30, [(FIELD, -0.03), (HEURISTIC, 0.01)]),
    ])
    text = "\n".join(report(tmp_path / "s", "coverage_delta"))
    assert "| 5 | 0-30 |" in text  # all states, up to the last step stored
    assert "| 2 | 10-19 | -0.0300" in text and "| 2 | 20-35 | -0.0200" in text
    assert "| 0-9 |" not in text
