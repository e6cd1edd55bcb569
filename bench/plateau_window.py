"""What a shorter plateau window would have ended trials at, read from finished evaluations.

    python bench/plateau_window.py results/evaluations/align30:action_field results/evaluations/align30:heuristic \
        --windows 3,5,7

A stop rule only ends a trial, so a trial under a shorter window is the recorded one up to where that
window would have stopped it: its final value is exact, not a simulation. Windows longer than the one the
evaluation ran with cannot be read back (those trials were already stopped). Paired against the trials as run;
each folder's task (its `config.json`) says which rule and metric.
"""

from __future__ import annotations

import argparse
import json
from dataclasses import replace
from pathlib import Path

import numpy as np

from robot_app.evaluation import read_results
from trials.stopping import StopRule


def stopped_value(values: list[float], rule: StopRule) -> float:
    """The metric at which ``rule`` ends a trial whose metric ran through ``values`` (``values[0]`` before any action)."""
    for actions in range(1, len(values)):
        if rule.reason(values[: actions + 1], actions):
            return values[actions]
    return values[-1]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", help="FOLDER:POLICY")
    parser.add_argument("--windows", default="3,5,7", help="plateau windows to try, in actions")
    args = parser.parse_args()
    windows = [int(w) for w in args.windows.split(",")]
    for run in args.runs:
        folder, policy = Path(run.rsplit(":", 1)[0]), run.rsplit(":", 1)[1]
        settings = folder / "config.json"
        task = json.loads(settings.read_text()).get("task", "smooth") if settings.exists() else "smooth"
        base = StopRule.for_task(task)
        key = "ious" if task == "align" else "coverages"
        trials = [list(r[key]) for r in read_results(folder) if r["policy"] == policy and key in r]
        if not trials:
            raise SystemExit(f"{run}: no finished trials with {key}")
        final = np.array([t[-1] for t in trials])
        cells = [f"{run} (n={len(trials)}, final {base.metric}, window {base.plateau_actions} as run): {final.mean():.3f}"]
        for w in windows:
            ended = np.array([stopped_value(t, replace(base, plateau_actions=w)) for t in trials])
            d = ended - final
            cells.append(f"window {w}: {ended.mean():.3f} ({d.mean():+.3f} ± {d.std(ddof=1) / np.sqrt(len(d)):.3f})")
        print("  ".join(cells))


if __name__ == "__main__":
    main()
