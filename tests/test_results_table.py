"""bench/results_table.py: one table from the rows of several evaluation folders."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

from bench import results_table


def _folder(root: Path, name: str, policy: str, finals: list[float], task: str = "smooth", max_actions: int = 10) -> Path:
    folder = root / name
    folder.mkdir()
    (folder / "config.json").write_text(json.dumps({"task": task, "max_actions": max_actions, "physics_version": 3}))
    rows = [{"policy": policy, "category": "long_sleeve", "difficulty": "hard", "seed": 1_000_000 + i,
             "coverages": [0.4, final], "decision_ms": [5.0]} for i, final in enumerate(finals)]
    (folder / "results.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    return folder


def test_the_smoothing_table_has_a_row_for_each_named_policy_of_each_folder(tmp_path, monkeypatch) -> None:
    a = _folder(tmp_path, "a", "heuristic", [0.6, 0.8])
    b = _folder(tmp_path, "b", "oracle", [0.9, 0.7, 0.8])
    out = tmp_path / "tables" / "smoothing"
    monkeypatch.setattr(sys, "argv", ["results_table", "--out", str(out), f"{a}:heuristic", f"{b}:oracle=best of K"])
    results_table.main()
    text = (out.parent / "smoothing_paper_tables.md").read_text()
    assert "| heuristic | 0.700 ± 0.100 (n=2) |" in text
    assert "| best of K | 0.800 ± 0.058 (n=3) |" in text
    assert (out.parent / "smoothing_coverage_vs_step.png").stat().st_size > 0


def test_folders_of_different_tasks_or_budgets_are_refused(tmp_path) -> None:
    a = _folder(tmp_path, "a", "heuristic", [0.6])
    b = _folder(tmp_path, "b", "heuristic", [0.3], task="align", max_actions=36)
    with pytest.raises(SystemExit, match="task"):
        results_table.gather([f"{a}:heuristic", f"{b}:heuristic"])


def test_a_policy_the_folder_does_not_hold_is_refused(tmp_path) -> None:
    a = _folder(tmp_path, "a", "heuristic", [0.6])
    with pytest.raises(SystemExit, match="no rows of policy 'oracle'"):
        results_table.gather([f"{a}:oracle"])
