"""bench/score_ranking.py: the states no checkpoint trained on, and the average of several action fields."""

from __future__ import annotations

import numpy as np
import torch

from bench.score_ranking import AveragedFields, unseen_states
from policies.store import DataStore
from policies.train_config import TrainConfig
from policies.training_data import TrainingData
from tests.test_training import _scene


def _store(path, seeds, rng):
    store = DataStore.create_or_open(path, 96, 128, {})
    for seed in seeds:
        store.append_scene(_scene(seed, 3, rng))
    return path


def test_unseen_states_are_the_validation_seeds_the_scenes_added_since_and_the_stores_never_named(tmp_path):
    rng = np.random.default_rng(0)
    a = _store(tmp_path / "a", range(0, 6), rng)  # states 0-5
    b = _store(tmp_path / "b", range(100, 103), rng)  # states 6-8
    data = TrainingData([DataStore.open(a), DataStore.open(b)], TrainConfig())
    counts = [6, 3]
    # Trained on a's first four scenes (seed 1 held out for validation); b did not exist yet.
    first = {"store": str(a), "scenes_per_store": [4], "validation_seeds": [1]}
    assert unseen_states(data, [a, b], counts, {"first": first}).tolist() == [1, 4, 5, 6, 7, 8]
    # A second model that saw all of both but held out seed 101: only what both left unseen remains.
    second = {"store": f"{a}, {b}", "scenes_per_store": [6, 3], "validation_seeds": [1, 101]}
    assert unseen_states(data, [a, b], counts, {"first": first, "second": second}).tolist() == [1, 7]
    # An older checkpoint without per-store counts saw the whole of each store it names.
    older = {"store": str(a), "validation_seeds": [2]}
    assert unseen_states(data, [a, b], counts, {"older": older}).tolist() == [2, 6, 7, 8]


class _Constant(torch.nn.Module):
    def __init__(self, value: float) -> None:
        super().__init__()
        self.value = value

    def forward(self, x: torch.Tensor) -> dict[str, torch.Tensor]:
        ones = torch.ones(len(x), 2, 3)
        return {"score": ones * self.value, "cos": -ones * self.value}


def test_the_average_of_several_fields_averages_each_map():
    out = AveragedFields([_Constant(1.0), _Constant(2.0), _Constant(6.0)])(torch.zeros(2, 3, 2, 3))
    assert torch.allclose(out["score"], torch.full((2, 2, 3), 3.0))
    assert torch.allclose(out["cos"], torch.full((2, 2, 3), -3.0))
