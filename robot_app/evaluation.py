"""Evaluation: every policy on the same seeded scenes, tables like the paper's.

A scene is (category, difficulty, seed) with seeds from the evaluation
split (never used for training). It is crumpled once and every policy
starts from that same state. Each finished (scene, policy) trial is
appended to ``results.jsonl`` at once, so an interrupted run keeps what it
finished and a rerun with the same folder resumes. A folder only resumes
with the settings and the network weights (by content, not by path) it was
started with, so that one table never mixes two models.
"""

from __future__ import annotations

import hashlib
import json
import multiprocessing as mp
import os
from collections.abc import Callable, Iterable
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from mock_hardware.physics import PHYSICS_VERSION, CellPhysics, physics_with
from policies.store import recorded_physics_version
from policies.splits import EVAL_SEED_START, check_split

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

    def __post_init__(self) -> None:
        from drivers.errors import ConfigError

        if self.targets not in TARGET_KINDS:
            raise ConfigError(f"unknown targets {self.targets!r}; choose {' or '.join(TARGET_KINDS)}")
        try:
            self.physics()
        except ValueError as exc:
            raise ConfigError(f"--physics: {exc}") from None

    def physics(self) -> CellPhysics:
        return physics_with(self.physics_changes.split())

    def scene_jobs(self) -> list[tuple[str, str, int]]:
        seeds = range(self.first_seed, self.first_seed + self.scenes)
        check_split(seeds, "eval")
        return [(c, d, s) for c in self.categories for d in self.difficulties for s in seeds]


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
                 "physics_version", "backend", "task", "pull_length_scale", "targets", "physics_changes")
# What a folder written before a key existed was run with.
_BEFORE_THE_KEY = {"repeat_radius_px": 0.0, "backend": "torch", "task": "smooth", "pull_length_scale": 1.0,
                   "targets": "paper", "physics_changes": ""}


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
    stale = _stale(before.get("weights", {}), rows, weights)
    if stale:
        name, old = next(iter(stale.items()))
        raise ConfigError(f"{out} holds {name} results of other weights (sha256 {old}, now {weights[name]}); "
                          "choose another --out for this checkpoint, or pass --replace to set those "
                          "results aside and run them again with these weights")
    return before


def _stale(before: dict[str, str], rows: list[dict], weights: dict[str, str]) -> dict[str, str]:
    """Policies with finished trials made by other weights than ``weights``: name -> old hash."""
    done = {r["policy"] for r in rows if "coverages" in r}
    return {n: before[n] for n, digest in weights.items() if n in done and before.get(n) not in (None, digest)}


def trial_folder(out: Path, row: dict) -> Path:
    return Path(out) / "trials" / f"{row['category']}_{row['difficulty']}_{row['seed']}_{row['policy']}"


def stale_policies(out: Path, weights: dict[str, str]) -> dict[str, str]:
    """Policies with results in ``out`` made by other weights than ``weights``: name -> old hash."""
    path = Path(out) / "config.json"
    before = json.loads(path.read_text()).get("weights", {}) if path.exists() else {}
    return _stale(before, read_results(out), weights)


def set_aside(out: Path, policy: str, tag: str) -> int:
    """Move ``policy``'s rows and trial folders to OUT/replaced/TAG/; return the rows moved.

    The rows are written there before they leave results.jsonl, and that
    file is replaced in one rename, so a kill at any point loses nothing.
    """
    out = Path(out)
    rows = read_results(out)
    moved = [r for r in rows if r["policy"] == policy]
    if not moved:
        return 0
    dest = out / "replaced" / tag
    (dest / "trials").mkdir(parents=True, exist_ok=True)
    with (dest / RESULTS_NAME).open("a") as fh:
        fh.writelines(json.dumps(r) + "\n" for r in moved)
        fh.flush()
        os.fsync(fh.fileno())
    for row in moved:
        folder = trial_folder(out, row)
        if folder.exists():
            folder.rename(dest / "trials" / folder.name)
    tmp = out / (RESULTS_NAME + ".tmp")
    tmp.write_text("".join(json.dumps(r) + "\n" for r in rows if r["policy"] != policy))
    os.replace(tmp, out / RESULTS_NAME)
    return len(moved)


def _policy(name: str, seed: int, config: EvalConfig):
    from robot_app.trial_setup import make_policy

    if name == "random":
        return make_policy(name, seed, task=config.task)  # its own stream per scene, reproducible
    from policies.registry import length_scale_for

    scale = length_scale_for(name, config.pull_length_scale)
    weights = checkpoint_path(name, config)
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
    cell = make_sim_cell(category, None, difficulty, seed, config.vertices, physics=config.physics())
    start = cell.snapshot()
    setup = SimTrialSetup(garment=category, difficulty=difficulty, seed=seed, vertices=config.vertices, task=config.task,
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
             replace: bool = False) -> list[dict]:
    """Run what is not yet in ``out`` and return every row there.

    With ``replace``, results of a named policy made by other weights are
    first set aside (``set_aside``) so that they run again with these.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    weights = weights_ids(config)
    if replace:
        for name, old in stale_policies(out, weights).items():
            set_aside(out, name, f"{name}_{old}")
    previous = check_resumable(out, config, weights)
    # Keep the hashes of policies run before but not named this time.
    weights = {**previous.get("weights", {}), **weights}
    (out / "config.json").write_text(json.dumps({**asdict(config), "weights": weights}, indent=2))
    done = {_key(r) for r in read_results(out) if "coverages" in r}
    jobs = []
    for job in config.scene_jobs():
        todo = tuple(p for p in config.policies if (p, *job) not in done)
        if todo:
            jobs.append((job, config, todo, out))
    total = len(config.scene_jobs())
    finished = total - len(jobs)
    if progress:
        progress(finished, total)
    path = out / RESULTS_NAME
    if path.exists() and path.stat().st_size and not path.read_bytes().endswith(b"\n"):
        with path.open("a") as fh:
            fh.write("\n")  # end the line a kill cut short, so the next row starts clean
    with path.open("a") as fh:
        for rows in _map(jobs, config.workers):
            for row in rows:
                fh.write(json.dumps(row) + "\n")
            fh.flush()
            os.fsync(fh.fileno())
            finished += 1
            if progress:
                progress(finished, total)
    return read_results(out)


def _map(jobs: list, workers: int) -> Iterable[list[dict]]:
    if workers <= 1 or len(jobs) <= 1:
        for job in jobs:
            yield _worker(job)
        return
    # spawn: a forked child inherits the parent's EGL context and hangs.
    with mp.get_context("spawn").Pool(min(workers, len(jobs)), initializer=_init_worker) as pool:
        yield from pool.imap_unordered(_worker, jobs)


# --- summaries -------------------------------------------------------------------------
@dataclass
class CellSummary:
    policy: str
    category: str
    difficulty: str
    n: int
    initial: float
    after_3: float
    after_3_se: float
    final: float
    final_se: float
    decision_ms: float
    errors: int = 0
    curve: list[float] = field(default_factory=list)  # mean coverage per step


def coverage_at(coverages: list[float], step: int) -> float:
    """Coverage after ``step`` actions; a trial that stopped earlier keeps its last value."""
    return coverages[min(step, len(coverages) - 1)]


def _mean_se(values: list[float]) -> tuple[float, float]:
    if not values:
        return float("nan"), float("nan")
    a = np.asarray(values, dtype=float)
    return float(a.mean()), float(a.std(ddof=1) / np.sqrt(len(a))) if len(a) > 1 else 0.0


def _ordered(named: Iterable, found: Iterable) -> list:
    """``named`` first, in its order, then what else was ``found``, in the order it was found."""
    return list(dict.fromkeys([*named, *found]))


def summarize(rows: list[dict], config: EvalConfig) -> list[CellSummary]:
    """Every policy and task in ``rows``: those ``config`` names first, then what earlier runs of the folder added.

    A folder only ever holds results of one set of outcome settings
    (``check_resumable``), so runs that added other tasks or policies compare.
    """
    policies = _ordered(config.policies, (r["policy"] for r in rows))
    tasks = _ordered(((c, d) for c in config.categories for d in config.difficulties),
                     ((r["category"], r["difficulty"]) for r in rows))
    out = []
    for policy in policies:
        for category, difficulty in tasks:
            mine = [r for r in rows if (r["policy"], r["category"], r["difficulty"]) == (policy, category, difficulty)]
            ok = [r for r in mine if "coverages" in r]
            if not mine:
                continue
            a3, a3_se = _mean_se([coverage_at(r["coverages"], 3) for r in ok])
            fin, fin_se = _mean_se([r["coverages"][-1] for r in ok])
            init, _ = _mean_se([r["coverages"][0] for r in ok])
            times = [t for r in ok for t in r["decision_ms"]]
            curve = [float(np.mean([coverage_at(r["coverages"], k) for r in ok])) for k in range(config.max_actions + 1)] if ok else []
            out.append(CellSummary(policy, category, difficulty, len(ok), init, a3, a3_se, fin, fin_se,
                                   float(np.mean(times)) if times else float("nan"), len(mine) - len(ok), curve))
    return out


def _policies_of(summaries: list[CellSummary]) -> list[str]:
    return _ordered((), (s.policy for s in summaries))


def _tasks_of(summaries: list[CellSummary]) -> list[tuple[str, str]]:
    return _ordered((), ((s.category, s.difficulty) for s in summaries))


def markdown_table(summaries: list[CellSummary], config: EvalConfig) -> str:
    """Rows: policies; columns: tasks, each 'after 3 / final' mean coverage (± s.e.), as in the paper's tables."""
    tasks = _tasks_of(summaries)
    by = {(s.policy, s.category, s.difficulty): s for s in summaries}
    head = "| policy | " + " | ".join(f"{c} {d}: 3 actions / final" for c, d in tasks) + " | decision ms |"
    lines = [head, "|" + " --- |" * (len(tasks) + 2)]
    for policy in _policies_of(summaries):
        cells = []
        times = []
        for c, d in tasks:
            s = by.get((policy, c, d))
            if s is None or s.n == 0:
                cells.append("—")
                continue
            cells.append(f"{s.after_3:.3f} ± {s.after_3_se:.3f} / {s.final:.3f} ± {s.final_se:.3f}")
            times.append(s.decision_ms)
        lines.append(f"| {policy} | " + " | ".join(cells) + f" | {np.nanmean(times) if times else float('nan'):.1f} |")
    n = {s.n for s in summaries}
    initial = ", ".join(f"{c} {d} {np.mean([s.initial for s in summaries if (s.category, s.difficulty) == (c, d)]):.3f}"
                        for c, d in tasks)
    lines.append("")
    lines.append(f"Scenes per garment and difficulty: {', '.join(map(str, sorted(n)))}; mean initial coverage: {initial}. "
                 f"Coverage from the runner's segmented image; ± is the standard error.")
    if config.physics_changes:
        lines.append(f"On a cell with other physics than today's: {config.physics_changes}.")
    return "\n".join(lines)


# The paper's simulation results (SPEC section 5), final coverage, for reading side by side.
PAPER_TABLE_I = {
    "FlingBot (paper)": {("long_sleeve", "hard"): 0.788, ("long_sleeve", "easy"): 0.920, ("towel", "hard"): 0.893},
    "Cloth Funnels (paper)": {("long_sleeve", "hard"): 0.792, ("long_sleeve", "easy"): 0.932, ("towel", "hard"): 0.921},
    "action field (paper)": {("long_sleeve", "hard"): 0.854, ("long_sleeve", "easy"): 0.989, ("towel", "hard"): 0.944},
}
PAPER_TIME_MS = {"FlingBot (paper)": 47.3, "Cloth Funnels (paper)": 186.0, "action field (paper)": 22.6}
PAPER_TABLE_II = {"action field (paper)": {"pants": 0.855, "skirt": 0.915, "dress": 0.917, "jumpsuit": 0.857}}
TABLE_I_TASKS = (("long_sleeve", "hard"), ("long_sleeve", "easy"), ("towel", "hard"), ("towel", "easy"))
TABLE_II_CATEGORIES = ("pants", "skirt", "dress", "jumpsuit", "tshirt")


def paper_tables(summaries: list[CellSummary], config: EvalConfig) -> str:
    """The paper's Table I (long sleeves hard/easy, rectangular cloth) and Table II (other categories, hard).

    Final coverage, mean ± s.e.; the paper's own figures are rows of their
    own (a different simulator and GPU), not a like-for-like comparison.
    """
    by = {(s.policy, s.category, s.difficulty): s for s in summaries}

    def cell(policy: str, category: str, difficulty: str) -> str:
        s = by.get((policy, category, difficulty))
        return f"{s.final:.3f} ± {s.final_se:.3f} (n={s.n})" if s is not None and s.n else "—"

    def decision(policy: str, tasks: list[tuple[str, str]]) -> str:
        times = [by[(policy, c, d)].decision_ms for c, d in tasks if (policy, c, d) in by and by[(policy, c, d)].n]
        return f"{np.nanmean(times):.1f}" if times else "—"

    lines = ["Table I: smoothing, trained on long sleeves; final coverage (≤ "
             f"{config.max_actions} actions), mean ± s.e.", ""]
    t1 = list(TABLE_I_TASKS)
    lines.append("| method | " + " | ".join(f"{c} {d}" for c, d in t1) + " | decision ms |")
    lines.append("|" + " --- |" * (len(t1) + 2))
    for policy in _policies_of(summaries):
        lines.append(f"| {policy} | " + " | ".join(cell(policy, c, d) for c, d in t1) + f" | {decision(policy, t1)} |")
    for name, figures in PAPER_TABLE_I.items():
        lines.append(f"| {name} | " + " | ".join(f"{figures[t]:.3f}" if t in figures else "—" for t in t1)
                     + f" | {PAPER_TIME_MS[name]} |")
    lines += ["", "Table II: generalisation, trained on long sleeves, hard crumple; final coverage, mean ± s.e.", ""]
    t2 = [(c, "hard") for c in TABLE_II_CATEGORIES]
    lines.append("| method | " + " | ".join(c for c, _ in t2) + " | decision ms |")
    lines.append("|" + " --- |" * (len(t2) + 2))
    for policy in _policies_of(summaries):
        lines.append(f"| {policy} | " + " | ".join(cell(policy, c, d) for c, d in t2) + f" | {decision(policy, t2)} |")
    for name, figures in PAPER_TABLE_II.items():
        lines.append(f"| {name} | " + " | ".join(f"{figures[c]:.3f}" if c in figures else "—" for c, _ in t2) + " | — |")
    lines += ["", "The paper's rows come from its own simulator and an A6000 GPU (SPEC section 5); "
              "this machine's rows from the simulated cell, seeds of the evaluation split, coverage from the segmented image."]
    return "\n".join(lines)


def write_reports(out: Path, rows: list[dict], config: EvalConfig) -> list[Path]:
    import csv

    out = Path(out)
    summaries = summarize(rows, config)
    md = out / "results.md"
    md.write_text(markdown_table(summaries, config) + "\n")
    tables = out / "paper_tables.md"
    tables.write_text(paper_tables(summaries, config) + "\n")
    (out / "results.json").write_text(json.dumps([asdict(s) for s in summaries], indent=2))
    with (out / "results.csv").open("w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(["policy", "category", "difficulty", "n", "initial", "after_3", "after_3_se", "final", "final_se",
                         "decision_ms", "errors"])
        for s in summaries:
            writer.writerow([s.policy, s.category, s.difficulty, s.n, f"{s.initial:.4f}", f"{s.after_3:.4f}",
                             f"{s.after_3_se:.4f}", f"{s.final:.4f}", f"{s.final_se:.4f}", f"{s.decision_ms:.2f}", s.errors])
    plot = out / "coverage_vs_step.png"
    plot_curves(summaries, plot, "mean coverage")
    return [md, tables, out / "results.csv", out / "results.json", plot]


def plot_curves(summaries: list, path: Path, ylabel: str, title: str = "") -> None:
    """One panel per task (category, difficulty): each policy's mean ``curve`` against actions."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tasks = _ordered((), ((s.category, s.difficulty) for s in summaries))
    if not tasks:
        return
    # Past four curves a legend inside the panel hides them: it goes under each panel instead.
    most = max(sum((s.category, s.difficulty) == t and bool(s.curve) for s in summaries) for t in tasks)
    below = 0.17 * most if most > 4 else 0.0
    fig, axes = plt.subplots(1, len(tasks), figsize=(4.2 * len(tasks) + 1.0 * bool(below), 3.4 + below),
                             squeeze=False, sharey=True)
    for ax, (c, d) in zip(axes[0], tasks):
        for s in summaries:
            if (s.category, s.difficulty) == (c, d) and s.curve:
                ax.plot(range(len(s.curve)), s.curve, marker="o", ms=3, label=f"{s.policy} (n={s.n})")
        ax.set_title(f"{title}{c}, {d}")
        ax.set_xlabel("actions")
        ax.grid(alpha=0.3)
        # In every panel: the scene counts differ from task to task.
        if below:
            ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.18), fontsize=7, frameon=False)
        else:
            ax.legend(loc="best", fontsize=7)
    axes[0][0].set_ylabel(ylabel)
    fig.tight_layout()
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)


@dataclass
class PairedDifference:
    category: str
    difficulty: str
    n: int
    mean_a: float
    mean_b: float
    difference: float  # mean of (a - b) over the scenes both ran
    se: float


def paired_final_coverage(rows_a: list[dict], policy_a: str, rows_b: list[dict], policy_b: str,
                          metric: str = "coverages") -> list[PairedDifference]:
    """Final coverage (``metric="ious"``: final IoU) of two policies over the scenes both finished,
    by category and difficulty.

    The rows may come from two folders: a scene is (category, difficulty, seed) on the
    cell both folders name, so the same seed is the same crumpled state.
    """
    def finals(rows: list[dict], policy: str) -> dict[tuple, float]:
        return {(r["category"], r["difficulty"], r["seed"]): r[metric][-1]
                for r in rows if r["policy"] == policy and metric in r}

    a, b = finals(rows_a, policy_a), finals(rows_b, policy_b)
    out = []
    for task in sorted({k[:2] for k in a.keys() & b.keys()}):
        keys = sorted(k for k in a.keys() & b.keys() if k[:2] == task)
        diff = np.array([a[k] - b[k] for k in keys])
        se = float(diff.std(ddof=1) / np.sqrt(len(diff))) if len(diff) > 1 else float("nan")
        out.append(PairedDifference(task[0], task[1], len(keys), float(np.mean([a[k] for k in keys])),
                                    float(np.mean([b[k] for k in keys])), float(diff.mean()), se))
    return out
