"""The learning curve: pooled and paired finals, refusals, and the table from finished points."""

from __future__ import annotations

import json
from dataclasses import asdict

import numpy as np
import pytest
from typer.testing import CliRunner

from drivers.errors import ConfigError
from policies.store import DataStore, SceneRecord
from robot_app.evaluation import RESULTS_NAME, EvalConfig
from robot_app.learning_curve import finals, fractions_of, pooled

FIRST = 1_000_000


def _row(policy: str, category: str, seed: int, final: float) -> dict:
    return {"policy": policy, "category": category, "difficulty": "hard", "seed": seed,
            "coverages": [0.4, final], "actions": 1, "stop_reason": "max actions"}


def _folder(path, rows: list[dict], config: EvalConfig) -> None:
    path.mkdir(parents=True, exist_ok=True)
    (path / "config.json").write_text(json.dumps({**asdict(config), "weights": {}}))
    (path / RESULTS_NAME).write_text("".join(json.dumps(r) + "\n" for r in rows))


def _store(path, seeds: int) -> None:
    rng = np.random.default_rng(0)
    store = DataStore.create_or_open(path, 96, 128, {})
    for seed in range(seeds):
        mask = np.zeros((96, 128), bool)
        mask[30:70, 40:90] = True
        store.append_scene(SceneRecord(rng.integers(0, 255, (96, 128, 3), dtype=np.uint8), mask, seed, 0, 0, 0.5, 0.4, {
            "action": np.array([[60.0, 50.0, 0.0, 10.0]]), "coverage_delta": np.array([0.01]),
            "iou_delta": np.array([0.0]), "slid_m": np.array([0.1]), "contact": np.ones(1, bool)}))


def test_fractions_are_shares_of_the_store():
    assert fractions_of("1,0.25,0.5,0.125") == [0.125, 0.25, 0.5, 1.0]
    for bad in ("0,1", "1.5", "half", ""):
        with pytest.raises(ConfigError, match="--fractions"):
            fractions_of(bad)


def test_pooled_finals_are_paired_over_the_same_scenes():
    config = EvalConfig(categories=("long_sleeve", "tshirt"), scenes=2)
    rows = [_row("action_field", c, FIRST + i, v) for (c, i), v in
            zip([("long_sleeve", 0), ("long_sleeve", 1), ("tshirt", 0), ("tshirt", 1)], [0.7, 0.8, 0.6, 0.5])]
    rows.append(_row("action_field", "tshirt", FIRST + 2, 0.99))  # past the scenes asked for: left out
    base = [_row("heuristic", r["category"], r["seed"], 0.6) for r in rows]
    mine, theirs = finals(rows, "action_field", config), finals(base, "heuristic", config)
    assert len(mine) == 4
    p = pooled("action_field", mine, theirs)
    assert p.mean == pytest.approx(0.65) and p.paired == pytest.approx(0.05)
    assert p.paired_se == pytest.approx(np.std([0.1, 0.2, 0.0, -0.1], ddof=1) / 2)
    with pytest.raises(ConfigError, match="baseline folder lacks 2"):
        pooled("action_field", mine, finals(base[:2], "heuristic", config))


def test_the_curve_is_tabulated_from_finished_points_and_refuses_a_baseline_of_other_settings(tmp_path):
    from robot_app.cli import app

    store = tmp_path / "data"
    _store(store, 8)
    config = EvalConfig(categories=("long_sleeve",), difficulties=("hard",), scenes=3, workers=1)
    seeds = range(FIRST, FIRST + 3)
    _folder(tmp_path / "base", [_row("heuristic", "long_sleeve", s, 0.60) for s in seeds]
            + [_row("action_field", "long_sleeve", s, 0.62) for s in seeds], config)

    def finished_run(tag: str, share: str, finals_: tuple[float, ...]) -> None:
        folder = tmp_path / "evals" / tag
        _folder(folder, [_row("action_field", "long_sleeve", s, v) for s, v in zip(seeds, finals_)], config)
        (folder / "training.json").write_text(json.dumps({"samples": 4 if share == "0.5" else 8, "seeds": 4 if share == "0.5" else 8}))

    for share, finals_ in (("0.5", (0.55, 0.60, 0.65)), ("1", (0.70, 0.72, 0.74))):
        finished_run(f"f{share}", share, finals_)
    args = ["ablation", "learning-curve", "--data", str(store), "--fractions", "0.5,1", "--runs", str(tmp_path / "runs"),
            "--evals", str(tmp_path / "evals"), "--baseline", str(tmp_path / "base"), "--categories", "long_sleeve",
            "--scenes", "3", "--workers", "1", "--out", str(tmp_path / "curve")]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    table = (tmp_path / "curve.md").read_text()
    assert "| 0.5 | 4 | 4 | 0.600 ± 0.029 | +0.000 ± 0.029 | 0.600 | 1: 0.600 |" in table
    assert "| 1 | 8 | 8 | 0.720 ± 0.012 | +0.120 ± 0.012 | 0.720 | 1: 0.720 |" in table
    assert "| action field (shipped) | 0.620 ± 0.000 | +0.020 ± 0.000 |" in table
    assert (tmp_path / "curve.png").stat().st_size > 0
    assert json.loads((tmp_path / "curve.json").read_text())["points"][1]["pulls"] == 8

    # A second training seed a point: its runs are read back beside the first, and each point is their mean by scene.
    for share, finals_ in (("0.5", (0.65, 0.70, 0.75)), ("1", (0.60, 0.62, 0.64))):
        finished_run(f"f{share}_seed1", share, finals_)
    result = CliRunner().invoke(app, args + ["--training-seeds", "0,1"])
    assert result.exit_code == 0, result.output
    table = (tmp_path / "curve.md").read_text()
    assert "| 0.5 | 4 | 4 | 0.650 ± 0.029 | +0.050 ± 0.029 | 0.650 | 2: 0.600, 0.700 |" in table
    assert "| 1 | 8 | 8 | 0.670 ± 0.012 | +0.070 ± 0.012 | 0.670 | 2: 0.720, 0.620 |" in table
    assert json.loads((tmp_path / "curve.json").read_text())["points"][1]["runs"] == pytest.approx([0.72, 0.62])
    for bad in ("-1", "one", ","):
        result = CliRunner().invoke(app, args + ["--training-seeds", bad])
        assert isinstance(result.exception, ConfigError) and "--training-seeds" in str(result.exception)

    # More seeds than the store holds, and a baseline made with another action budget: refused, nothing trained.
    result = CliRunner().invoke(app, args + ["--max-seeds", "9"])
    assert isinstance(result.exception, ConfigError) and "the stores hold 8 scene seeds" in str(result.exception)
    _folder(tmp_path / "base", [], EvalConfig(categories=("long_sleeve",), scenes=3, max_actions=5))
    result = CliRunner().invoke(app, args)
    assert isinstance(result.exception, ConfigError) and "other trial settings" in str(result.exception)
    assert not (tmp_path / "runs").exists()
