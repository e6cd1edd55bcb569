"""Data generation survives one seed's unexpected failure and says which seeds it left out."""

from __future__ import annotations

import numpy as np
import pytest

from drivers.errors import ConfigError
from policies.store import DataStore
from robot_app import datagen, expert_data
from robot_app.datagen import GenerationConfig
from robot_app.expert_data import ExpertDataConfig
from robot_app.seed_failures import RunIncomplete
from tests.test_training import _scene


def _scenes_failing_on(failing: set[int]):
    def fake(seed: int, config) -> object:
        if seed in failing:
            raise RuntimeError(f"TopologyException on seed {seed}")
        return _scene(seed, 3, np.random.default_rng(seed))
    return fake


def test_a_failing_seed_is_left_out_reported_and_retried_by_the_same_command(tmp_path, monkeypatch, capsys):
    out = tmp_path / "store"
    monkeypatch.setattr(datagen, "generate_scene", _scenes_failing_on({2}))
    with pytest.raises(RunIncomplete, match=r"1 seed\(s\) failed and were left out \(2;.*Run the same command again"):
        datagen.generate(out, range(5), GenerationConfig())
    assert sorted(DataStore.open(out).scene_seeds()) == [0, 1, 3, 4]  # the seeds after it ran too
    assert "seed 2 failed and was left out (RuntimeError: TopologyException on seed 2)" in capsys.readouterr().err
    monkeypatch.setattr(datagen, "generate_scene", _scenes_failing_on(set()))
    datagen.generate(out, range(5), GenerationConfig())
    assert sorted(DataStore.open(out).scene_seeds()) == [0, 1, 2, 3, 4]


def test_failures_in_a_row_stop_the_run_and_a_deliberate_error_stops_it_at_once(tmp_path, monkeypatch):
    monkeypatch.setattr(datagen, "generate_scene", _scenes_failing_on({1, 2, 3}))
    with pytest.raises(RunIncomplete, match=r"3 seeds in a row failed \(1, 2, 3;"):
        datagen.generate(tmp_path / "a", range(10), GenerationConfig())
    assert sorted(DataStore.open(tmp_path / "a").scene_seeds()) == [0]  # it did not go on to seed 4

    def bad_input(seed: int, config) -> object:
        raise ConfigError("no checkpoint at nowhere.pt; pass --checkpoint")

    monkeypatch.setattr(datagen, "generate_scene", bad_input)
    with pytest.raises(ConfigError, match="no checkpoint at nowhere.pt"):
        datagen.generate(tmp_path / "b", range(10), GenerationConfig())


def test_the_expert_generator_leaves_a_failed_seed_out_without_calling_it_empty(tmp_path, monkeypatch):
    out = tmp_path / "expert"
    failing = _scenes_failing_on({7})
    monkeypatch.setattr(expert_data, "generate_seed", lambda seed, config: [failing(seed, config)])
    with pytest.raises(RunIncomplete, match=r"\(7;"):
        expert_data.generate_expert(out, range(5, 9), ExpertDataConfig())
    store = DataStore.open(out)
    assert sorted(store.scene_seeds()) == [5, 6, 8]
    assert 7 not in store.attrs.get("empty_seeds", [])  # so a resumed run tries it again
