"""bench/plateau_window.py: where a shorter plateau window would have ended a recorded trial."""

from __future__ import annotations

from dataclasses import replace

from bench.plateau_window import stopped_value
from trials.stopping import StopRule


def test_a_shorter_window_ends_the_recorded_trial_where_its_plateau_begins():
    ious = [0.10, 0.30, 0.305, 0.30, 0.29, 0.28, 0.45, 0.50]
    rule = StopRule.for_alignment()
    assert stopped_value(ious, rule) == 0.50  # the 10-action window never fires: the trial ran to its end
    assert stopped_value(ious, replace(rule, plateau_actions=3)) == 0.29  # actions 2-4 gain nothing over action 1's 0.30
    assert stopped_value(ious, replace(rule, plateau_actions=5)) == 0.50  # the rise at action 6 comes in time
