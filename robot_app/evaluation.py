"""Evaluation: every policy on the same seeded scenes (the tables: ``robot_app/eval_summary.py``).

A scene is (category, difficulty, seed) with seeds from the evaluation
split (never used for training). It is crumpled once and every policy
starts from that same state. Each finished (scene, policy) trial is
appended to ``results.jsonl`` at once, so an interrupted run keeps what it
finished and a rerun with the same folder resumes (a finished trial whose row
was lost is read back from its trial record). A folder only resumes
with the settings and the network weights (by content, not by path) it was
started with, so that one table never mixes two models.
"""

from __future__ import annotations

import hashlib
import json
import multiprocessing as mp
import os
import traceback
from collections.abc import Callable, Iterable
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from mock_hardware.physics import PHYSICS_VERSION, CellPhysics, physics_with
from policies.store import recorded_physics_version
from policies.splits import EVAL_SEED_START, check_split
from robot_app.seed_failures import SeedFailures

RESULTS_NAME = "results.jsonl"
TARGET_KINDS = ("paper", "random")
# Seeds an evaluation scene's random target pose (scene seed, this); training's stream is another.
EVAL_TARGET_STREAM = 4242


@dataclass(frozen=True)
class EvalConfig:
    policies: tuple[str, ...] = ("action_field", "heuristic", "random")
    categories: tuple[str, ...] = ("long_sleeve", "tshirt")
    difficulties: tuple[str, ...] = ("hard",)
    scenes: int = 30
    first_seed: int = EVAL_SEED_START
    max_actions: int = 10
    # 0 turns the plateau stop off: every trial makes max_actions.
    plateau_actions: int = 3
    plateau_epsilon: float = 0.01
    repeat_radius_px: float = 32.0  # trials.runner.TrialConfig
    vertices: int = 400
    physics_version: int = PHYSICS_VERSION  # the simulated cell's physics and meshes
    checkpoint: str | None = None  # action field; None: the shipped one
    sam_checkpoint: str | None = None  # spatial-action-map baseline; None: its default path
    workers: int = 2
    # Runtime of the learned policies (policies/inference.py); bf16 can move a decision.
    backend: str = "torch"
    # "smooth" (coverage) or "align" (IoU with the paper's target pose; policies/targets.py).
    task: str = "smooth"
    # Pull lengths of the action field and the heuristic times this (1: as they say).
    pull_length_scale: float = 1.0
    # Alignment targets: "paper" (the paper's pose) or "random" (a pose drawn from each scene's seed that the
    # garment fits in view at; the learned policy then needs a target-conditioned model).
    targets: str = "paper"
    # Changes to today's physics, "KEY=VALUE ..." (mock_hardware/physics.py physics_with), to see what another
    # cell would give; "" is today's cell, the one every store and table is made on.
    physics_changes: str = ""
    # The simulated camera's RMS depth error at the table, mm (mock_hardware/depth_noise.py); 0: exact depth.
    depth_noise_mm: float = 0.0
    # Users' outline files, each evaluated as a category of its own named by the file's stem: name -> path,
    # and name -> the sha256 of the file (a folder resumes an outline only with the same content).
    garment_files: dict[str, str] = field(default_factory=dict)
    garment_digests: dict[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        from drivers.errors import ConfigError

        if self.targets not in TARGET_KINDS:
            raise ConfigError(f"unknown targets {self.targets!r}; choose {' or '.join(TARGET_KINDS)}")
        try:
            self.physics()
        except ValueError as exc:
            raise ConfigError(f"--physics: {exc}") from None
        if not 0 <= self.depth_noise_mm <= 20:
            raise ConfigError(f"--depth-noise-mm must be 0-20 (a RealSense at 1.25 m errs 3-6 mm), not {self.depth_noise_mm}")

    def physics(self) -> CellPhysics:
        return physics_with(self.physics_changes.split())

    def scene_jobs(self) -> list[tuple[str, str, int]]:
        seeds = range(self.first_seed, self.first_seed + self.scenes)
        check_split(seeds, "eval")
        return [(c, d, s) for c in self.categories for d in self.difficulties for s in seeds]


def outline_categories(paths: Iterable[Path]) -> tuple[dict[str, str], dict[str, str]]:
    """Check users' outline files and name each by its stem: (name -> path, name -> sha256 of the file)."""
    from drivers.errors import ConfigError
    from mock_hardware.garments import CATEGORIES, load_outline_file
    from mock_hardware.scene import SimCameraConfig

    files: dict[str, str] = {}
    digests: dict[str, str] = {}
    for path in map(Path, paths):
        load_outline_file(path, max_extent_m=SimCameraConfig().view_extent_m)  # a clear error for a bad file
        name = path.stem
        if name in CATEGORIES:
            raise ConfigError(f"garment file {path} is named like the catalogue's {name!r}; rename the file "
                              "(its stem names its rows)")
        if name in files:
            raise ConfigError(f"garment files {files[name]} and {path} share the name {name!r}; rename one "
                              "(a file's stem names its rows)")
        files[name] = str(path)
        digests[name] = _sha256(path)[:16]
    return files, digests


def _key(row: dict) -> tuple:
    return row["policy"], row["category"], row["difficulty"], row["seed"]


def read_results(out: Path) -> list[dict]:
    path = Path(out) / RESULTS_NAME
    if not path.exists():
        return []
    rows = []
    for line in path.read_text().splitlines():
        try:
            rows.append(json.loads(line))
        except json.JSONDecodeError:
            continue  # a line cut short by a kill: that trial runs again
    return rows


# Policies built in this process (a worker runs many scenes), by what builds them.
_POLICIES: dict[tuple, object] = {}


# Settings that change a trial's outcome; a folder resumes only with the same ones.
_OUTCOME_KEYS = ("max_actions", "plateau_actions", "plateau_epsilon", "repeat_radius_px", "vertices",
                 "physics_version", "backend", "task", "pull_length_scale", "targets", "physics_changes", "depth_noise_mm")
# What a folder written before a key existed was run with.
_BEFORE_THE_KEY = {"repeat_radius_px": 0.0, "backend": "torch", "task": "smooth", "pull_length_scale": 1.0,
                   "targets": "paper", "physics_changes": "", "depth_noise_mm": 0.0}


def recorded_setting(before: dict, key: str, config: EvalConfig):
    """The value of outcome setting ``key`` a folder's ``config.json`` (``before``) was run with."""
    if key == "physics_version":
        return recorded_physics_version(before)  # also under its older name, cell_version
    return before.get(key, _BEFORE_THE_KEY.get(key, getattr(config, key)))


def same_outcome_settings(before: dict, config: EvalConfig) -> bool:
    """Whether a folder's ``config.json`` (``before``) was run with ``config``'s outcome settings."""
    return all(recorded_setting(before, key, config) == getattr(config, key) for key in _OUTCOME_KEYS)


def checkpoint_path(name: str, config: EvalConfig) -> Path | None:
    """The weights file a learned policy of ``config`` uses (None for the baselines without one)."""
    from policies.registry import policy_kind, task_checkpoint

    kind = policy_kind(name)
    if kind.network == "action_field":
        any_target = config.task == "align" and config.targets == "random"
        return Path(config.checkpoint) if config.checkpoint else task_checkpoint(name, config.task, any_target)
    if kind.network == "spatial_action_map":
        return Path(config.sam_checkpoint) if config.sam_checkpoint else task_checkpoint(name, config.task)
    return None


def _sha256(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def weights_ids(config: EvalConfig) -> dict[str, str]:
    """Content hash of each learned policy's weights, by policy name."""
    ids = {}
    for name in config.policies:
        path = checkpoint_path(name, config)
        if path is not None and path.exists():
            ids[name] = _sha256(path)[:16]
    return ids


def check_resumable(out: Path, config: EvalConfig, weights: dict[str, str]) -> dict:
    """Refuse to add trials to a folder made with other settings or other weights.

    Returns the folder's previous ``config.json`` (empty for a new folder).
    """
    from drivers.errors import ConfigError

    path = Path(out) / "config.json"
    before = json.loads(path.read_text()) if path.exists() else {}
    rows = read_results(out) if before else []
    if not rows:
        return before
    for key in _OUTCOME_KEYS:
        previous = recorded_setting(before, key, config)
        if previous != getattr(config, key):
            # No setting brings old physics back: only another folder helps.
            advice = "choose another --out" if key == "physics_version" else "rerun with those settings or choose another --out"
            now = getattr(config, key)
            shown = (repr(previous), repr(now)) if isinstance(now, str) else (previous, now)  # '' must show
            raise ConfigError(f"{out} holds results made with {key}={shown[0]}, not {shown[1]}; {advice}")
    changed = _changed(before.get("garment_digests", {}), config.garment_digests, {r["category"] for r in rows})
    if changed:
        name, old = next(iter(changed.items()))
        raise ConfigError(f"{out} holds results on another outline named {name!r} (sha256 {old}, now "
                          f"{config.garment_digests[name]}); rename the changed file or choose another --out")
    stale = _stale(before.get("weights", {}), rows, weights)
    if stale:
        name, old = next(iter(stale.items()))
        raise ConfigError(f"{out} holds {name} results of other weights (sha256 {old}, now {weights[name]}); "
                          "choose another --out for this checkpoint, or pass --replace to set those "
                          "results aside and run them again with these weights")
    return before


def _stale(before: dict[str, str], rows: list[dict], weights: dict[str, str]) -> dict[str, str]:
    """Policies with finished trials made by other weights than ``weights``: name -> old hash."""
    return _changed(before, weights, {r["policy"] for r in rows if "coverages" in r})


def _changed(before: dict[str, str], now: dict[str, str], done: set[str]) -> dict[str, str]:
    """Names in ``done`` whose recorded hash in ``before`` is not the one in ``now``: name -> old hash."""
    return {n: before[n] for n, digest in now.items() if n in done and before.get(n) not in (None, digest)}


def trial_folder(out: Path, row: dict) -> Path:
    return Path(out) / "trials" / f"{row['category']}_{row['difficulty']}_{row['seed']}_{row['policy']}"


def stale_policies(out: Path, weights: dict[str, str]) -> dict[str, str]:
    """Policies with results in ``out`` made by other weights than ``weights``: name -> old hash."""
    path = Path(out) / "config.json"
    before = json.loads(path.read_text()).get("weights", {}) if path.exists() else {}
    return _stale(before, read_results(out), weights)


def set_aside_config(settings: dict, policy: str) -> dict:
    """The settings of a set-aside folder: OUT's own, narrowed to ``policy`` and the weights it ran with."""
    weights = settings.get("weights", {})
    return {**settings, "policies": [policy], "weights": {policy: weights[policy]} if policy in weights else {}}


def _write_whole(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` through a rename: a kill leaves the old file or the new one, never half."""
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def set_aside(out: Path, policy: str, tag: str) -> int:
    """Move ``policy``'s rows and trial folders to OUT/replaced/TAG/; return the rows moved.

    The rows are written there before they leave results.jsonl, and that
    file is replaced in one rename, so a kill at any point loses nothing.
    OUT's settings go with them (``set_aside_config``), so that ``compare``
    and the tables still read the old rows as an evaluation of their own.
    """
    out = Path(out)
    rows = read_results(out)
    moved = [r for r in rows if r["policy"] == policy]
    if not moved:
        return 0
    dest = out / "replaced" / tag
    (dest / "trials").mkdir(parents=True, exist_ok=True)
    settings = out / "config.json"
    if settings.exists() and not (dest / "config.json").exists():
        aside = set_aside_config(json.loads(settings.read_text()), policy)
        _write_whole(dest / "config.json", json.dumps(aside, indent=2))
    with (dest / RESULTS_NAME).open("a") as fh:
        fh.writelines(json.dumps(r) + "\n" for r in moved)
        fh.flush()
        os.fsync(fh.fileno())
    for row in moved:
        folder = trial_folder(out, row)
        if folder.exists():
            folder.rename(dest / "trials" / folder.name)
    _write_whole(out / RESULTS_NAME, "".join(json.dumps(r) + "\n" for r in rows if r["policy"] != policy))
    return len(moved)


def _policy(name: str, seed: int, config: EvalConfig):
    from policies.registry import length_scale_for, policy_kind
    from robot_app.trial_setup import make_policy

    scale = length_scale_for(name, config.pull_length_scale)
    weights = checkpoint_path(name, config)
    if name == "random" or policy_kind(name).simulated_only:
        # Built per scene: their random pulls (the oracles' candidates and nudges) draw from the scene's own stream,
        # whatever this worker ran before, so a scene's row does not depend on the schedule.
        return make_policy(name, seed, weights, config.backend, config.task, scale)
    # Everything that makes the policy: one process may evaluate several checkpoints in turn (an ablation).
    stamp = weights.stat().st_mtime_ns if weights is not None and weights.exists() else None
    key = (name, config.task, scale, config.backend, str(weights), stamp)
    if key not in _POLICIES:
        _POLICIES[key] = make_policy(name, seed, weights, config.backend, config.task, scale)
    return _POLICIES[key]


def run_scene(job: tuple[str, str, int], config: EvalConfig, todo: tuple[str, ...], out: Path) -> list[dict]:
    """Crumple one scene and run each policy in ``todo`` from that state."""
    from drivers.errors import RobotAppError
    from robot_app.sim_setup import make_sim_cell
    from robot_app.trial_setup import SimTrialSetup, runner_on_cell
    from trials.runner import TrialConfig
    from trials.stopping import StopRule

    category, difficulty, seed = job
    outline_file = config.garment_files.get(category)  # None: a catalogue garment
    garment_file = Path(outline_file) if outline_file else None
    cell = make_sim_cell(category, garment_file, difficulty, seed, config.vertices, physics=config.physics())
    start = cell.snapshot()
    setup = SimTrialSetup(garment=category, garment_file=garment_file, difficulty=difficulty, seed=seed, vertices=config.vertices, task=config.task,
                          depth_noise_mm=config.depth_noise_mm,
                          target_pose=scene_target_pose(cell, seed) if config.targets == "random" else None)
    if config.task == "align":
        stop = StopRule.for_alignment(config.max_actions, config.plateau_epsilon, config.plateau_actions)
    else:
        stop = StopRule(max_actions=config.max_actions, plateau_epsilon=config.plateau_epsilon,
                        plateau_actions=config.plateau_actions)
    rows = []
    for name in todo:
        cell.restore(start)
        row = {"policy": name, "category": category, "difficulty": difficulty, "seed": seed}
        folder = trial_folder(out, row)
        runner = runner_on_cell(cell, setup, _policy(name, seed, config), folder,
                                TrialConfig(stop=stop, rerun=False, repeat_radius_px=config.repeat_radius_px,
                                            repeat_min_gain=config.plateau_epsilon), echo=lambda _: None)
        try:
            result = runner.run()
        except RobotAppError as exc:
            rows.append({**row, "error": str(exc)})
            continue
        except Exception:  # a fault of this one trial (the simulator, a library): reported, the evaluation goes on
            rows.append({**row, "error": "unexpected failure", "traceback": traceback.format_exc()})
            continue
        decision_ms = [t["policy"] for t in result.timings_ms if "policy" in t]
        rows.append({**row, "coverages": result.coverages, "actions": result.actions, "stop_reason": result.stop_reason,
                     "decision_ms": decision_ms, **({"ious": result.ious} if result.ious else {})})
    return rows


def scene_target_pose(cell, seed: int):
    """The random alignment target of evaluation scene ``seed``: a pose its garment fits in view at."""
    from policies.targets import random_fitting_pose

    camera = cell.camera
    return random_fitting_pose(cell.outline, camera.intrinsics(), camera.T_world_camera(),
                               np.random.default_rng([int(seed), EVAL_TARGET_STREAM]))


def _worker(args) -> list[dict]:
    return run_scene(*args)


def _init_worker() -> None:
    os.environ["OMP_NUM_THREADS"] = "1"
    import torch

    torch.set_num_threads(1)


def evaluate(out: Path, config: EvalConfig, progress: Callable[[int, int], None] | None = None,
             replace: bool = False, failures: SeedFailures | None = None) -> list[dict]:
    """Run what is not yet in ``out`` and return every row there.

    With ``replace``, results of a named policy made by other weights are
    first set aside (``set_aside``) so that they run again with these.
    A trial that fails unexpectedly is noted in ``failures`` (reported at once; a few in a row stop the run)
    and runs again next time; given no ``failures``, the run raises at its end if any trial failed, and a
    caller that passes its own calls ``finish`` when it has written its reports.
    """
    out = Path(out)
    own_failures = failures is None
    failures = SeedFailures(out, "trial") if failures is None else failures
    out.mkdir(parents=True, exist_ok=True)
    weights = weights_ids(config)
    if replace:
        for name, old in stale_policies(out, weights).items():
            set_aside(out, name, f"{name}_{old}")
    previous = check_resumable(out, config, weights)
    # Keep the hashes of policies run before but not named this time.
    weights = {**previous.get("weights", {}), **weights}
    # The same for the outline files of earlier runs, so that a changed file is refused later too.
    outlines = {key: {**previous.get(key, {}), **getattr(config, key)} for key in ("garment_files", "garment_digests")}
    (out / "config.json").write_text(json.dumps({**asdict(config), **outlines, "weights": weights}, indent=2))
    path = out / RESULTS_NAME
    if path.exists() and path.stat().st_size and not path.read_bytes().endswith(b"\n"):
        with path.open("a") as fh:
            fh.write("\n")  # end the line a kill cut short, so the next row starts clean
    jobs = _jobs_to_run(out, config)
    recovered = recovered_rows(out, config, jobs)
    if recovered:
        with path.open("a") as fh:
            fh.writelines(json.dumps(row) + "\n" for row in recovered)
        jobs = _jobs_to_run(out, config)
    total = len(config.scene_jobs())
    finished = total - len(jobs)
    if progress:
        progress(finished, total)
    with path.open("a") as fh:
        for rows in _map(jobs, config.workers):
            for row in rows:
                fh.write(json.dumps(row) + "\n")
            fh.flush()
            os.fsync(fh.fileno())
            finished += 1
            if progress:
                progress(finished, total)
            for row in rows:
                failures.note(trial_name(row), row.get("traceback"))
    if own_failures:
        failures.finish()
    return read_results(out)


def trial_name(row: dict) -> str:
    return f"{row['category']} {row['difficulty']} {row['seed']} ({row['policy']})"


def _jobs_to_run(out: Path, config: EvalConfig) -> list[tuple]:
    """(scene, config, policies still to run there, out) for each scene with a policy not yet in ``out``."""
    done = {_key(r) for r in read_results(out) if "coverages" in r}
    jobs = []
    for job in config.scene_jobs():
        todo = tuple(p for p in config.policies if (p, *job) not in done)
        if todo:
            jobs.append((job, config, todo, out))
    return jobs


def recovered_rows(out: Path, config: EvalConfig, jobs: list[tuple]) -> list[dict]:
    """The rows of trials still to run whose record in ``out`` is whole: ended by the stop rule, of this
    scene, policy and task, after its weights were last written.

    Such a row was lost between the trial's end line and results.jsonl (a kill between the two, or the file
    replaced under a running evaluation); the trial need not run again.
    """
    rows = []
    for (category, difficulty, seed), _, todo, _ in jobs:
        for name in todo:
            row = {"policy": name, "category": category, "difficulty": difficulty, "seed": seed}
            recovered = _row_from_record(row, trial_folder(out, row), config)
            if recovered is not None:
                rows.append(recovered)
    return rows


def _row_from_record(row: dict, folder: Path, config: EvalConfig) -> dict | None:
    """``row`` completed from the trial record in ``folder`` as ``run_scene`` writes it; None unless that
    record is a finished trial of this row's scene and policy, made after the policy's weights."""
    from trials.record import RECORD_NAME, read_record

    if not (folder / RECORD_NAME).exists():
        return None
    record = read_record(folder)
    if not record.finished or "coverages" not in record.end:
        return None
    start = record.start
    category = "custom" if row["category"] in config.garment_files else row["category"]  # as the record has it
    if (start.get("policy"), start.get("category"), start.get("difficulty"), start.get("seed"),
            start.get("task", "smooth")) != (row["policy"], category, row["difficulty"], row["seed"], config.task):
        return None
    weights = checkpoint_path(row["policy"], config)
    if weights is not None and weights.exists() and weights.stat().st_mtime > float(record.end.get("time", 0.0)):
        return None  # made before these weights: another model's trial
    ious = record.end.get("ious")
    return {**row, "coverages": record.end["coverages"], "actions": record.end["actions"],
            "stop_reason": record.end["stop_reason"],
            "decision_ms": [s["timings_ms"]["policy"] for s in record.steps if "policy" in s["timings_ms"]],
            **({"ious": ious} if ious else {})}


def _map(jobs: list, workers: int) -> Iterable[list[dict]]:
    if workers <= 1 or len(jobs) <= 1:
        for job in jobs:
            yield _worker(job)
        return
    # spawn: a forked child inherits the parent's EGL context and hangs.
    with mp.get_context("spawn").Pool(min(workers, len(jobs)), initializer=_init_worker) as pool:
        yield from pool.imap_unordered(_worker, jobs)
