"""bench/pull_predictability.py: rankers of a store's labelled pulls, and the height features of its pulls."""

from __future__ import annotations

import argparse

import numpy as np
import pytest

from bench.pull_predictability import (HEIGHT_FEATURES, TARGET_FEATURES, step_range, height_features, paired_line,
                                      picks, target_features)


def test_a_ranker_that_knows_the_gains_picks_each_states_best_and_the_paired_line_says_by_how_much():
    rng = np.random.default_rng(0)
    state = np.repeat(np.arange(20), 6)
    gain = rng.normal(0.0, 0.02, len(state))
    hits, picked = picks(gain, gain, state, np.arange(len(state)))
    assert hits.all() and np.allclose(picked, [gain[state == s].max() for s in range(20)])
    line = paired_line("knower against anti", gain, -gain, gain, state, np.arange(len(state)))
    spread = np.mean([gain[state == s].max() - gain[state == s].min() for s in range(20)])
    assert line.startswith(f"knower against anti: {spread:+.4f} ± ") and line.endswith("(20 states)")


def test_height_features_read_the_pile_under_the_pull_and_along_its_path():
    heights = np.zeros((1, 96, 128), np.float32)
    heights[0, 40:50, 60:70] = 0.03  # a 3 cm pile
    pulls = {"scene": np.zeros(2, int),
             # from the pile's middle 20 px to the right; from the bare table across the pile
             "action": np.array([[64.0, 44.0, 0.0, 20.0], [40.0, 45.0, 0.0, 40.0]], np.float32)}
    features = dict(zip(HEIGHT_FEATURES, height_features(heights, pulls).T))
    assert features["height_at_start"].tolist() == pytest.approx([30.0, 0.0])
    assert features["max_height_on_path"].tolist() == pytest.approx([30.0, 30.0])
    assert features["height_at_end"].tolist() == pytest.approx([0.0, 0.0])
    assert features["height_range_near_start"][0] == pytest.approx(0.0)  # the pile's top is flat within 2 px


def test_target_features_say_whether_a_pull_carries_cloth_outside_the_target_into_it():
    mask = np.zeros((1, 96, 128), bool)
    mask[0, 40:56, 20:50] = True  # the cloth, left of its target
    target = np.zeros((1, 96, 128), bool)
    target[0, 40:56, 70:100] = True
    scenes = {"mask": mask, "target": target}
    pulls = {"scene": np.zeros(2, int),
             # from the cloth 40 px right, into the target; from the cloth 20 px left, away from it
             "action": np.array([[40.0, 48.0, 0.0, 40.0], [40.0, 48.0, np.pi, 20.0]], np.float32)}
    features = dict(zip(TARGET_FEATURES, target_features(scenes, pulls).T))
    assert features["toward_target"].tolist() == pytest.approx([1.0, -1.0], abs=0.01)
    assert features["start_outside_target"].tolist() == [1.0, 1.0]
    assert features["end_in_target"].tolist() == [1.0, 0.0]
    radius = np.sqrt(mask.sum() / np.pi)
    assert features["start_to_target"][0] == pytest.approx(30.0 / radius, rel=0.05)  # 30 px to column 70


def test_a_step_range_is_two_whole_numbers_in_order():
    assert step_range("15-35") == (15, 35) and step_range("0-0") == (0, 0)
    for bad in ("35-15", "15", "a-b", "-3-4"):
        with pytest.raises(argparse.ArgumentTypeError, match="is not LO-HI"):
            step_range(bad)
