"""A learning curve of the action field: final coverage against the labelled pulls it was trained on.

Each point trains the same recipe from scratch on the first share of a store's scene seeds (pinned to
the first ``max_seeds`` so that a store still growing does not move the points), and is evaluated on the
same hard scenes; a baseline folder (the project's evaluation of the heuristic and the shipped model on
those scenes) gives the lines to beat and the paired differences.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np

from drivers.errors import ConfigError
from robot_app.evaluation import EvalConfig, read_results, same_outcome_settings


@dataclass(frozen=True)
class PooledFinal:
    """Final coverage over the scenes of every category at once, and paired against a baseline."""

    policy: str
    scenes: int
    mean: float
    se: float
    paired: float | None = None  # mean of (this - baseline) over the same scenes
    paired_se: float | None = None


@dataclass(frozen=True)
class CurvePoint:
    fraction: float
    pulls: int  # labelled pulls the model saw (before pruning)
    seeds: int  # scene seeds they came from
    final: PooledFinal  # per scene, the mean over the point's training runs
    per_category: dict[str, float]
    runs: tuple[float, ...] = ()  # each training run's own mean final coverage


def training_seeds_of(text: str) -> list[int]:
    try:
        values = list(dict.fromkeys(int(v) for v in text.split(",") if v.strip()))
    except ValueError:
        values = []
    if not values or any(v < 0 for v in values):
        raise ConfigError(f"--training-seeds {text!r}: give seeds >= 0, e.g. 0,1,2")
    return values


def run_tag(share: float, training_seed: int, recipe_seed: int) -> str:
    """The folder name of one training run of a point; the recipe's own seed keeps the name of a curve of one
    run a point, so its finished runs are read back."""
    return f"f{share:g}" if training_seed == recipe_seed else f"f{share:g}_seed{training_seed}"


def mean_over_runs(runs: list[dict[tuple, float]]) -> dict[tuple, float]:
    """Per scene, the mean final coverage over the runs that all finished it: a point's outcome with the
    run-to-run spread of training averaged out, still paired by scene with the baseline."""
    keys = set.intersection(*(set(r) for r in runs))
    return {k: float(np.mean([r[k] for r in runs])) for k in keys}


def fractions_of(text: str) -> list[float]:
    try:
        values = sorted({float(v) for v in text.split(",") if v.strip()})
    except ValueError:
        values = []
    if not values or any(not 0.0 < v <= 1.0 for v in values):
        raise ConfigError(f"--fractions {text!r}: give shares in (0, 1], e.g. 0.125,0.25,0.5,1")
    return values


def finals(rows: list[dict], policy: str, config: EvalConfig) -> dict[tuple, float]:
    """Final coverage of ``policy`` by scene (category, difficulty, seed) over ``config``'s scenes."""
    seeds = range(config.first_seed, config.first_seed + config.scenes)
    return {(r["category"], r["difficulty"], r["seed"]): r["coverages"][-1] for r in rows
            if r.get("policy") == policy and "coverages" in r and r["category"] in config.categories
            and r["difficulty"] in config.difficulties and r["seed"] in seeds}


def pooled(policy: str, values: dict[tuple, float], baseline: dict[tuple, float] | None = None) -> PooledFinal:
    if not values:
        raise ConfigError(f"no finished trials of {policy}")
    v = np.array(list(values.values()))
    se = float(v.std(ddof=1) / np.sqrt(len(v))) if len(v) > 1 else float("nan")
    if baseline is None:
        return PooledFinal(policy, len(v), float(v.mean()), se)
    keys = sorted(values.keys() & baseline.keys())
    if len(keys) < len(values):
        raise ConfigError(f"the baseline folder lacks {len(values) - len(keys)} of {policy}'s scenes; "
                          "evaluate the baseline on them first (robot-app eval ... --out BASELINE)")
    d = np.array([values[k] - baseline[k] for k in keys])
    d_se = float(d.std(ddof=1) / np.sqrt(len(d))) if len(d) > 1 else float("nan")
    return PooledFinal(policy, len(v), float(v.mean()), se, float(d.mean()), d_se)


def baseline_rows(folder: Path, config: EvalConfig) -> list[dict]:
    """The rows of the baseline folder, refused when it ran with other outcome settings."""
    path = Path(folder) / "config.json"
    if not path.exists():
        raise ConfigError(f"{folder} is not an evaluation folder (no config.json); run `robot-app eval` into it "
                          "or name another --baseline")
    before = json.loads(path.read_text())
    # The baseline's own backend and checkpoint do not matter: only how its trials were run.
    if not same_outcome_settings({**before, "backend": config.backend}, config):
        raise ConfigError(f"{folder} ran with other trial settings (actions, stop rule, physics or task) than "
                          "this curve; name a baseline evaluated with the same ones")
    return read_results(Path(folder))


def per_category(values: dict[tuple, float]) -> dict[str, float]:
    cats = sorted({k[0] for k in values})
    return {c: float(np.mean([v for k, v in values.items() if k[0] == c])) for c in cats}


def write_curve(points: list[CurvePoint], references: list[PooledFinal], config: EvalConfig, out: Path) -> list[Path]:
    """The table (Markdown), the plot (PNG) and the figures (JSON) of a learning curve."""
    cats = ", ".join(config.categories)
    lines = [f"Learning curve of the action field: final coverage over {config.scenes} hard scenes each of {cats} "
             f"(pooled, mean ± s.e.), at most {config.max_actions} actions; each point trained from scratch with the "
             "same recipe, its final coverage per scene the mean over its training runs (seeds); paired against the "
             "heuristic on the same scenes.", "",
             "| share of the store | scene seeds | labelled pulls | final coverage | paired vs heuristic | "
             + " | ".join(config.categories) + " | training runs, each |",
             "| --- | --- | --- | --- | --- | " + " | ".join("---" for _ in config.categories) + " | --- |"]
    for p in points:
        lines.append(f"| {p.fraction:g} | {p.seeds} | {p.pulls} | {p.final.mean:.3f} ± {p.final.se:.3f} | "
                     f"{p.final.paired:+.3f} ± {p.final.paired_se:.3f} | "
                     + " | ".join(f"{p.per_category.get(c, float('nan')):.3f}" for c in config.categories)
                     + f" | {len(p.runs)}: " + ", ".join(f"{r:.3f}" for r in p.runs) + " |")
    lines += ["", "| reference | final coverage | paired vs heuristic |", "| --- | --- | --- |"]
    for r in references:
        paired = "—" if r.paired is None or r.policy == "heuristic" else f"{r.paired:+.3f} ± {r.paired_se:.3f}"
        lines.append(f"| {r.policy} | {r.mean:.3f} ± {r.se:.3f} | {paired} |")
    out.parent.mkdir(parents=True, exist_ok=True)
    md, png, js = out.with_suffix(".md"), out.with_suffix(".png"), out.with_suffix(".json")
    md.write_text("\n".join(lines) + "\n")
    js.write_text(json.dumps({"points": [asdict(p) for p in points], "references": [asdict(r) for r in references],
                              "evaluation": asdict(config)}, indent=2) + "\n")
    _plot(points, references, png)
    return [md, png, js]


def _plot(points: list[CurvePoint], references: list[PooledFinal], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.8, 3.8))
    x = [p.pulls for p in points]
    ax.errorbar(x, [p.final.mean for p in points], yerr=[p.final.se for p in points], marker="o", capsize=3,
                label="action field, trained from scratch")
    if any(len(p.runs) > 1 for p in points):
        ax.scatter([p.pulls for p in points for _ in p.runs], [r for p in points for r in p.runs], s=12,
                   color="C0", alpha=0.4, label="each training run")
    for r, style in zip(references, ("--", ":", "-.")):
        ax.axhline(r.mean, color="k", linestyle=style, linewidth=1, label=f"{r.policy} ({r.mean:.3f})")
    ax.set_xscale("log", base=2)
    ax.set_xlabel("labelled pulls trained on")
    ax.set_ylabel("final coverage (hard scenes)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def training_facts(last: Path) -> dict:
    """What a trained checkpoint saw: labelled pulls (``samples``), kept pulls, scene seeds, and the
    ``max_seeds`` it was pinned to (absent before the option existed); from its metadata."""
    import torch

    extra = torch.load(last, map_location="cpu", weights_only=False).get("extra", {})
    data = extra.get("data", {})
    facts = {k: data[k] for k in ("store", "samples", "kept", "seeds", "physics_version") if k in data}
    if extra.get("train_config", {}).get("max_seeds") is not None:
        facts["max_seeds"] = int(extra["train_config"]["max_seeds"])
    return facts


def point_config(base: EvalConfig, last: Path) -> EvalConfig:
    return replace(base, policies=("action_field",), checkpoint=str(last))
