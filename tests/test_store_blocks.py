"""bench/store_blocks.py: two blocks of a store's seeds side by side."""

from __future__ import annotations

import numpy as np
import pytest

from bench.store_blocks import report
from policies.store import PROPOSERS, DataStore, SceneRecord

FIELD, UNIFORM = PROPOSERS.index("action_field"), PROPOSERS.index("random")


def _store(path, states: list[tuple[int, list[tuple[int, float]]]]) -> None:
    store = DataStore.create_or_open(path, 96, 128, {"generation": {}})
    mask = np.zeros((96, 128), bool)
    mask[30:70, 40:90] = True
    for seed, pulls in states:
        n = len(pulls)
        store.append_scene(SceneRecord(np.zeros((96, 128, 3), np.uint8), mask, seed, 0, 0, 0.5, 0.1, {
            "action": np.tile([60.0, 50.0, 0.0, 10.0], (n, 1)), "coverage_delta": np.array([g for _, g in pulls]),
            "iou_delta": np.zeros(n), "slid_m": np.full(n, 0.1), "contact": np.ones(n, bool),
            "proposer": np.array([p for p, _ in pulls])}, step=1))


def test_each_block_holds_its_own_seeds_states_and_gains(tmp_path) -> None:
    _store(tmp_path / "s", [(10, [(FIELD, 0.04), (UNIFORM, -0.02)]), (11, [(FIELD, 0.02), (UNIFORM, 0.00)]),
                            (20, [(FIELD, 0.10), (UNIFORM, 0.06)]), (21, [(FIELD, 0.08), (UNIFORM, 0.04)])])
    lines = report(tmp_path / "s", 20, "coverage_delta").splitlines()
    row = {line.split(" | ")[0].strip("| "): line.split(" | ")[1:] for line in lines if line.startswith("| ")}
    assert row["labelled states"] == ["2", "2 |"] and row["scene seeds"] == ["2", "2 |"]
    early, late = row["coverage_delta of a pull"]
    assert early.startswith("+0.0100") and late.startswith("+0.0700")
    assert row["a state's best pull"][0].startswith("+0.0300") and row["a state's best pull"][1].startswith("+0.0900")
    assert row["share of pulls above 0.01"] == ["0.500", "1.000 |"]
    assert row["pulls by action_field"][0].startswith("+0.0300")


def test_a_split_that_leaves_one_block_empty_is_refused(tmp_path) -> None:
    _store(tmp_path / "s", [(10, [(FIELD, 0.04)]), (11, [(FIELD, 0.02)])])
    with pytest.raises(SystemExit, match="fewer than two states"):
        report(tmp_path / "s", 5, "coverage_delta")
