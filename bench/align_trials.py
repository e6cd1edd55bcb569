"""Alignment trials of an experimental policy on `robot-app eval --task align`'s scenes, in a folder that pairs with
its folders: the same hard long sleeves, stop rule and rows, resumed per seed (the bench scripts' shared part)."""

from __future__ import annotations

import json
import multiprocessing as mp
from collections.abc import Callable, Sequence
from pathlib import Path


def alignment_trial_row(cell, seed: int, policy, name: str, out: Path) -> dict:
    """One trial of ``policy`` on ``cell`` (the hard long sleeve of ``seed``) as a row of eval's results.jsonl."""
    from robot_app.trial_setup import SimTrialSetup, runner_on_cell
    from trials.runner import TrialConfig
    from trials.stopping import StopRule

    setup = SimTrialSetup(garment="long_sleeve", difficulty="hard", seed=seed, vertices=400, task="align")
    stop = StopRule.for_alignment(36, 0.01, 10)
    runner = runner_on_cell(cell, setup, policy, out / "trials" / f"long_sleeve_hard_{seed}_{name}",
                            TrialConfig(stop=stop, rerun=False, repeat_radius_px=32.0, repeat_min_gain=0.01),
                            echo=lambda _: None)
    result = runner.run()
    return {"policy": name, "category": "long_sleeve", "difficulty": "hard", "seed": seed,
            "coverages": result.coverages, "actions": result.actions, "stop_reason": result.stop_reason,
            "ious": result.ious}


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
