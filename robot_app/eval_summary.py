"""What an evaluation folder's rows say: per-cell summaries, the Markdown tables (the paper's layout
among them), CSV and JSON, coverage-per-step curves, and paired differences between two policies."""

from __future__ import annotations

import json
from collections.abc import Callable, Iterable, Iterator
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from robot_app.evaluation import EvalConfig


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


def cells_of(rows: list[dict], config: EvalConfig) -> Iterator[tuple[tuple[str, str, str], list[dict]]]:
    """Each (policy, category, difficulty) that ``rows`` hold, with its rows: the ones ``config`` names first,
    in its order, then what earlier runs of the folder added."""
    policies = _ordered(config.policies, (r["policy"] for r in rows))
    tasks = _ordered(((c, d) for c in config.categories for d in config.difficulties),
                     ((r["category"], r["difficulty"]) for r in rows))
    for policy in policies:
        for category, difficulty in tasks:
            mine = [r for r in rows if (r["policy"], r["category"], r["difficulty"]) == (policy, category, difficulty)]
            if mine:
                yield (policy, category, difficulty), mine


def failed_scenes(mine: list[dict], finished: list[dict]) -> int:
    """Scenes of one cell whose trial failed and did not finish since (a rerun retries a failed trial)."""
    return len({r["seed"] for r in mine} - {r["seed"] for r in finished})


def summarize(rows: list[dict], config: EvalConfig) -> list[CellSummary]:
    """Every policy and task in ``rows``: those ``config`` names first, then what earlier runs of the folder added.

    A folder only ever holds results of one set of outcome settings
    (``check_resumable``), so runs that added other tasks or policies compare.
    """
    out = []
    for (policy, category, difficulty), mine in cells_of(rows, config):
        ok = [r for r in mine if "coverages" in r]
        a3, a3_se = _mean_se([coverage_at(r["coverages"], 3) for r in ok])
        fin, fin_se = _mean_se([r["coverages"][-1] for r in ok])
        init, _ = _mean_se([r["coverages"][0] for r in ok])
        times = [t for r in ok for t in r["decision_ms"]]
        curve = [float(np.mean([coverage_at(r["coverages"], k) for r in ok])) for k in range(config.max_actions + 1)] if ok else []
        out.append(CellSummary(policy, category, difficulty, len(ok), init, a3, a3_se, fin, fin_se,
                               float(np.mean(times)) if times else float("nan"), failed_scenes(mine, ok), curve))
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
    if config.depth_noise_mm:
        lines.append(f"The simulated camera's depth erred {config.depth_noise_mm:g} mm RMS at the table "
                     "(mock_hardware/depth_noise.py); its depth is otherwise exact.")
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
    summaries = summarize(rows, config)
    columns = ["policy", "category", "difficulty", "n", "initial", "after_3", "after_3_se", "final", "final_se",
               "decision_ms", "errors"]
    def row(s: CellSummary) -> list:
        return [s.policy, s.category, s.difficulty, s.n, f"{s.initial:.4f}", f"{s.after_3:.4f}", f"{s.after_3_se:.4f}",
                f"{s.final:.4f}", f"{s.final_se:.4f}", f"{s.decision_ms:.2f}", s.errors]
    tables = {"results.md": markdown_table(summaries, config), "paper_tables.md": paper_tables(summaries, config)}
    return write_summary_files(Path(out), summaries, tables, columns, row, "coverage_vs_step.png", "mean coverage")


def write_summary_files(out: Path, summaries: list, tables: dict[str, str], columns: list[str],
                        row: Callable[[Any], list], plot_name: str, ylabel: str, title: str = "") -> list[Path]:
    """An evaluation folder's reports: each Markdown table, the summaries as JSON and as CSV (``columns``, one
    ``row`` a summary), and the curves; returns their paths in that order."""
    import csv

    paths = []
    for name, text in tables.items():
        (out / name).write_text(text + "\n")
        paths.append(out / name)
    (out / "results.json").write_text(json.dumps([asdict(s) for s in summaries], indent=2))
    with (out / "results.csv").open("w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(columns)
        writer.writerows(row(s) for s in summaries)
    plot_curves(summaries, out / plot_name, ylabel, title)
    return [*paths, out / "results.csv", out / "results.json", out / plot_name]


# Wider than this, a row of panels is too small to read.
PANELS_PER_ROW = 5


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
    cols = min(len(tasks), PANELS_PER_ROW)
    rows = -(-len(tasks) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols + 1.0 * bool(below), (3.4 + below) * rows),
                             squeeze=False, sharey=True)
    # One colour a policy in every panel, whichever policies a panel lacks.
    policies = _ordered((), (s.policy for s in summaries))
    palette = [f"C{i}" for i in range(10)] if len(policies) <= 10 else list(plt.cm.tab20.colors)
    colours = {p: palette[i % len(palette)] for i, p in enumerate(policies)}
    for ax, (c, d) in zip(axes.flat, tasks):
        for s in summaries:
            if (s.category, s.difficulty) == (c, d) and s.curve:
                ax.plot(range(len(s.curve)), s.curve, marker="o", ms=3, color=colours[s.policy],
                        label=f"{s.policy} (n={s.n})")
        ax.set_title(f"{title}{c}, {d}")
        ax.set_xlabel("actions")
        ax.grid(alpha=0.3)
        # In every panel: the scene counts differ from task to task.
        if below:
            ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.18), fontsize=7, frameon=False)
        else:
            ax.legend(loc="best", fontsize=7)
    for ax in axes.flat[len(tasks):]:
        ax.set_visible(False)
    for row in axes:
        row[0].set_ylabel(ylabel)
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


def final_values(rows: list[dict], policy: str, metric: str = "coverages") -> dict[tuple, float]:
    """Each finished scene's (category, difficulty, seed) and its last ``metric`` value for one policy."""
    return {(r["category"], r["difficulty"], r["seed"]): r[metric][-1]
            for r in rows if r["policy"] == policy and metric in r}


def mean_over_runs(runs: list[tuple[list[dict], str]], metric: str = "coverages") -> list[dict]:
    """One row per scene that every run finished, its final ``metric`` the runs' mean (policy ``"mean"``).

    Several training runs of one recipe end apart by more than their recipes do; judged by scene as the
    mean of its runs, a recipe is compared without the draw of one run.
    """
    finals = [final_values(rows, policy, metric) for rows, policy in runs]
    shared = sorted(set.intersection(*(set(f) for f in finals)))
    return [{"policy": "mean", "category": c, "difficulty": d, "seed": s,
             metric: [float(np.mean([f[(c, d, s)] for f in finals]))]} for c, d, s in shared]


def paired_final_coverage(rows_a: list[dict], policy_a: str, rows_b: list[dict], policy_b: str,
                          metric: str = "coverages") -> list[PairedDifference]:
    """Final coverage (``metric="ious"``: final IoU) of two policies over the scenes both finished,
    by category and difficulty, then over all of them (category "all") where there are several.

    The rows may come from two folders: a scene is (category, difficulty, seed) on the
    cell both folders name, so the same seed is the same crumpled state.
    """
    def paired(keys: list[tuple], category: str, difficulty: str) -> PairedDifference:
        diff = np.array([a[k] - b[k] for k in keys])
        se = float(diff.std(ddof=1) / np.sqrt(len(diff))) if len(diff) > 1 else float("nan")
        return PairedDifference(category, difficulty, len(keys), float(np.mean([a[k] for k in keys])),
                                float(np.mean([b[k] for k in keys])), float(diff.mean()), se)

    a, b = final_values(rows_a, policy_a, metric), final_values(rows_b, policy_b, metric)
    shared = sorted(a.keys() & b.keys())
    tasks = sorted({k[:2] for k in shared})
    out = [paired([k for k in shared if k[:2] == task], *task) for task in tasks]
    if len(tasks) > 1:
        out.append(paired(shared, "all", ""))
    return out
