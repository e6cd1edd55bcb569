"""Alignment results: IoU with the target after 10 and after 36 actions, in the paper's layout.

Rows of ``results.jsonl`` written by an ``eval --task align`` run carry
``ious`` (IoU after each step, step 0 first); a trial that stopped early
keeps its last value, as coverage does in the smoothing tables.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from robot_app.evaluation import EvalConfig
from robot_app.eval_summary import _mean_se, _ordered, cells_of, coverage_at, failed_scenes, write_summary_files

# SPEC section 5: IoU after 10 / 36 actions (Cloth Funnels and the action field at 36 only).
PAPER_ALIGNMENT = {
    "Cloth Funnels (paper)": (None, 0.535),
    "action field (paper)": (None, 0.580),
    "λs = 0 (paper)": (0.482, 0.536),
    "λs = 1 (paper)": (0.506, 0.557),
    "λs = 10 (paper)": (0.530, 0.612),
    "λs = 25 (paper)": (0.560, 0.621),
    "λs = 100 (paper)": (0.537, 0.573),
}
EARLY, LATE = 10, 36


@dataclass
class AlignmentSummary:
    policy: str
    category: str
    difficulty: str
    n: int
    initial_iou: float
    iou_early: float  # after EARLY actions
    iou_early_se: float
    iou_late: float  # after LATE actions (or the trial's last)
    iou_late_se: float
    final_coverage: float
    decision_ms: float
    errors: int = 0
    curve: list[float] = field(default_factory=list)


def summarize_alignment(rows: list[dict], config: EvalConfig) -> list[AlignmentSummary]:
    out = []
    for (policy, category, difficulty), mine in cells_of(rows, config):
        ok = [r for r in mine if "ious" in r]
        early, early_se = _mean_se([coverage_at(r["ious"], EARLY) for r in ok])
        late, late_se = _mean_se([coverage_at(r["ious"], LATE) for r in ok])
        initial, _ = _mean_se([r["ious"][0] for r in ok])
        coverage, _ = _mean_se([r["coverages"][-1] for r in ok])
        times = [t for r in ok for t in r["decision_ms"]]
        curve = [float(np.mean([coverage_at(r["ious"], k) for r in ok])) for k in range(config.max_actions + 1)] if ok else []
        out.append(AlignmentSummary(policy, category, difficulty, len(ok), initial, early, early_se, late, late_se,
                                    coverage, float(np.mean(times)) if times else float("nan"),
                                    failed_scenes(mine, ok), curve))
    return out


def alignment_table(summaries: list[AlignmentSummary], config: EvalConfig) -> str:
    """Rows: policies, then the paper's; per task: IoU after 10 / after 36 actions (± s.e.)."""
    tasks = _ordered((), ((s.category, s.difficulty) for s in summaries))
    by = {(s.policy, s.category, s.difficulty): s for s in summaries}
    early, late = min(EARLY, config.max_actions), min(LATE, config.max_actions)
    random_targets = getattr(config, "targets", "paper") == "random"
    # The paper measured long sleeves over 36 actions: its rows sit beside such a column only.
    paper_rows = not random_targets and late == LATE and any(c == "long_sleeve" for c, _ in tasks)
    goal = "a random target pose per scene (drawn from its seed)" if random_targets else "the paper's target pose"
    lines = [f"Alignment to {goal}: IoU after {early} / {late} actions, mean ± s.e.", "",
             "| method | " + " | ".join(f"{c} {d}" for c, d in tasks) + " | final coverage | decision ms |",
             "|" + " --- |" * (len(tasks) + 3)]
    for policy in _ordered((), (s.policy for s in summaries)):
        cells, coverage, times = [], [], []
        for c, d in tasks:
            s = by.get((policy, c, d))
            if s is None or s.n == 0:
                cells.append("—")
                continue
            cells.append(f"{s.iou_early:.3f} ± {s.iou_early_se:.3f} / {s.iou_late:.3f} ± {s.iou_late_se:.3f} (n={s.n})")
            coverage.append(s.final_coverage)
            times.append(s.decision_ms)
        lines.append(f"| {policy} | " + " | ".join(cells) +
                     f" | {np.mean(coverage) if coverage else float('nan'):.3f} | "
                     f"{np.nanmean(times) if times else float('nan'):.1f} |")
    for name, (early, at_36) in (PAPER_ALIGNMENT if paper_rows else {}).items():
        text = f"{early:.3f} / {at_36:.3f}" if early is not None else f"— / {at_36:.3f}"
        lines.append(f"| {name} | " + " | ".join(text if c == "long_sleeve" else "—" for c, _ in tasks) + " | — | — |")
    initial = ", ".join(f"{c} {d} {np.mean([s.initial_iou for s in summaries if (s.category, s.difficulty) == (c, d)]):.3f}"
                        for c, d in tasks)
    lines += ["", f"Mean initial IoU: {initial}. IoU of the runner's segmented mask with the target mask in the "
              "camera image; a trial that stopped early (IoU plateau) keeps its last IoU." +
              (" The paper's rows are its own simulator's (long sleeves)." if paper_rows else "")]
    return "\n".join(lines)


def write_alignment_reports(out: Path, rows: list[dict], config: EvalConfig) -> list[Path]:
    summaries = summarize_alignment(rows, config)
    columns = ["policy", "category", "difficulty", "n", "initial_iou", f"iou_{EARLY}", f"iou_{EARLY}_se",
               f"iou_{LATE}", f"iou_{LATE}_se", "final_coverage", "decision_ms", "errors"]
    def row(s) -> list:
        return [s.policy, s.category, s.difficulty, s.n, f"{s.initial_iou:.4f}", f"{s.iou_early:.4f}",
                f"{s.iou_early_se:.4f}", f"{s.iou_late:.4f}", f"{s.iou_late_se:.4f}", f"{s.final_coverage:.4f}",
                f"{s.decision_ms:.2f}", s.errors]
    return write_summary_files(Path(out), summaries, {"results.md": alignment_table(summaries, config)}, columns, row,
                               "iou_vs_step.png", "mean IoU with the target", "alignment: ")

