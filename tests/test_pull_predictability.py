"""bench/pull_predictability.py: rankers of a store's labelled pulls, and the height features of its pulls."""

from __future__ import annotations

import numpy as np
import pytest

from bench.pull_predictability import HEIGHT_FEATURES, height_features, paired_line, picks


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
