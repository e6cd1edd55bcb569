"""Trials of an experimental policy on `robot-app eval`'s scenes (alignment by default), in a folder that pairs with
its folders: the same hard scenes, stop rule and rows, resumed per seed (the bench scripts' shared part)."""

from __future__ import annotations

import json
import multiprocessing as mp
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from policies.base import PolicyDecision


class HandOver:
    """``first`` for the first ``first_actions`` decisions of a trial, then ``then``. The target goes to ``then``,
    and to ``first`` too unless it does not align (``first_aligns=False``: a smoothing policy); the table goes to
    both that read the cloth's height."""

    def __init__(self, first, then, first_actions: int, name: str, first_aligns: bool = True) -> None:
        self.first, self.then, self.first_actions, self.name = first, then, first_actions, name
        self.first_aligns = first_aligns
        self.decisions = 0

    def set_target(self, target_mask: np.ndarray) -> None:
        for policy in (self.first, self.then) if self.first_aligns else (self.then,):
            policy.set_target(target_mask)
        self.decisions = 0  # a new trial

    def set_table(self, T_base_camera: np.ndarray, plane) -> None:
        for policy in (self.first, self.then):
            if hasattr(policy, "set_table"):
                policy.set_table(T_base_camera, plane)

    def act(self, frame, mask: np.ndarray, k: int = 5) -> PolicyDecision:
        t0 = time.perf_counter()
        self.decisions += 1
        policy = self.first if self.decisions <= self.first_actions else self.then
        decision = policy.act(frame, mask, k)
        return PolicyDecision(decision.action, decision.candidates, decision.field, time.perf_counter() - t0)


def trial_row(cell, seed: int, policy, name: str, out: Path, task: str = "align", garment: str = "long_sleeve") -> dict:
    """One trial of ``policy`` on ``cell`` (the hard ``garment`` of ``seed``) as a row of eval's results.jsonl, with
    eval's stop rule for ``task``: alignment 36 actions or 10 without an IoU gain of 0.01, smoothing 10 or 3."""
    from robot_app.trial_setup import SimTrialSetup, runner_on_cell
    from trials.runner import TrialConfig
    from trials.stopping import StopRule

    setup = SimTrialSetup(garment=garment, difficulty="hard", seed=seed, vertices=400, task=task)
    stop = (StopRule.for_alignment(36, 0.01, 10) if task == "align"
            else StopRule(max_actions=10, plateau_epsilon=0.01, plateau_actions=3))
    runner = runner_on_cell(cell, setup, policy, out / "trials" / f"{garment}_hard_{seed}_{name}",
                            TrialConfig(stop=stop, rerun=False, repeat_radius_px=32.0, repeat_min_gain=0.01),
                            echo=lambda _: None)
    result = runner.run()
    return {"policy": name, "category": garment, "difficulty": "hard", "seed": seed,
            "coverages": result.coverages, "actions": result.actions, "stop_reason": result.stop_reason,
            **({"ious": result.ious} if result.ious else {})}


def alignment_trial_row(cell, seed: int, policy, name: str, out: Path) -> dict:
    """One alignment trial of the hard long sleeve of ``seed`` (``trial_row``)."""
    return trial_row(cell, seed, policy, name, out)


def seeds_to_run(out: Path, first_seed: int, scenes: int, settings: dict) -> list[int]:
    """The seeds not yet in ``out``; a folder made with other settings is refused."""
    from mock_hardware.physics import PHYSICS_VERSION

    settings = {"task": "align", "physics_version": PHYSICS_VERSION, **settings}
    out.mkdir(parents=True, exist_ok=True)
    results, config = out / "results.jsonl", out / "config.json"
    done = {json.loads(line)["seed"] for line in results.read_text().splitlines()} if results.exists() else set()
    if done and json.loads(config.read_text()) != settings:
        raise SystemExit(f"{out} holds trials made with other settings ({config}); choose another --out")
    config.write_text(json.dumps(settings, indent=2))
    return [s for s in range(first_seed, first_seed + scenes) if s not in done]


def run_in_pool(out: Path, jobs: Sequence[tuple], run: Callable[[tuple], dict], workers: int,
                initializer: Callable, initargs: tuple) -> None:
    """Each job's row appended to ``out``/results.jsonl as it comes (spawned workers, each set up once)."""
    with mp.get_context("spawn").Pool(workers, initializer=initializer, initargs=initargs) as pool:
        for row in pool.imap_unordered(run, jobs):
            with (out / "results.jsonl").open("a") as fh:
                fh.write(json.dumps(row) + "\n")
            measure, values = ("IoU", row["ious"]) if row.get("ious") else ("coverage", row["coverages"])
            print(f"seed {row['seed']}: {measure} {values[0]:.3f} -> {values[-1]:.3f} in {row['actions']} actions",
                  flush=True)
