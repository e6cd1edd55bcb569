"""``robot-app ablation shape-loss``: the paper's λs ablation for alignment, trained and evaluated in one command.

Each λs trains from the same start on the same stores (``runs/<prefix><λs>``, resumed when already there) and is
evaluated on the same scenes (``results/evaluations/<prefix><λs>``, resumed); the table pairs every λs with λs = 0.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from drivers.errors import ConfigError
from robot_app.long_jobs import stops_cleanly

ablation_app = typer.Typer(help="Ablations that train and evaluate several models in one command.", no_args_is_help=True)


def _lambdas(text: str) -> list[float]:
    try:
        values = [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        values = []
    if not values or any(v < 0 for v in values):
        raise ConfigError(f"--lambdas {text!r}: give non-negative weights, e.g. 0,1,10,25,100")
    return values


@ablation_app.command("shape-loss")
@stops_cleanly("each λs finished is in its --runs and --evals folders; the same command resumes")
def shape_loss(
    data: Annotated[list[Path], typer.Option(help="Stores to train on (repeat), e.g. data/long_sleeve_expert.")],
    lambdas: Annotated[str, typer.Option(help="Comma-separated shape-loss weights λs.")] = "0,1,10,25,100",
    config: Annotated[Path, typer.Option(help="Training config (its lambda_s is replaced by each λs).")] = Path("configs/align.toml"),
    init_from: Annotated[Optional[Path], typer.Option(help="Start every model from this checkpoint.")] = Path("policies/checkpoints/action_field.pt"),
    runs: Annotated[Path, typer.Option(help="Training folders: RUNS/ls<λs>.")] = Path("runs/align"),
    evals: Annotated[Path, typer.Option(help="Evaluation folders: EVALS/ls<λs>.")] = Path("results/evaluations/align_ablation"),
    scenes: Annotated[int, typer.Option(help="Hard long-sleeve evaluation scenes per λs.", min=1)] = 30,
    workers: Annotated[int, typer.Option(help="Evaluation worker processes.", min=1)] = 2,
    max_actions: Annotated[int, typer.Option(help="Actions per trial (the paper's 36).", min=1)] = 36,
    epochs: Annotated[Optional[int], typer.Option(help="Override the config's epochs.", min=1)] = None,
    out: Annotated[Path, typer.Option(help="Table (Markdown) and plot (PNG) are written here, without suffix.")] = Path("results/tables/shape_loss_ablation"),
) -> None:
    """Train the alignment model for each λs, evaluate each on the same hard long sleeves, tabulate IoU after 10 and 36."""
    from policies.train import train
    from policies.train_config import load_train_config
    from robot_app.datagen import scene_targets
    from robot_app.evaluation import EvalConfig, evaluate
    from robot_app.eval_summary import paired_final_coverage
    from robot_app.alignment_report import summarize_alignment, write_alignment_reports

    weights = _lambdas(lambdas)
    results = []
    for ls in weights:
        tag = f"ls{ls:g}"
        cfg = load_train_config(config, {"lambda_s": ls, "epochs": epochs})
        last = runs / tag / "last.pt"
        eval_config = EvalConfig(policies=("action_field",), categories=("long_sleeve",), difficulties=("hard",),
                                 scenes=scenes, max_actions=max_actions, plateau_actions=10, workers=workers, task="align",
                                 checkpoint=str(last))
        finished = finished_rows(evals / tag, eval_config)
        if finished is not None and not last.exists():
            # Its training folder is gone (another machine) but its evaluation is whole: reuse it, do not retrain.
            typer.echo(f"λs = {ls:g}: reading the finished evaluation in {evals / tag} ({runs / tag} holds no model)")
            rows = finished
        else:
            typer.echo(f"λs = {ls:g}: training in {runs / tag}")
            last = train(data, runs / tag, cfg, progress=typer.echo, init_from=init_from, target_provider=scene_targets)
            typer.echo(f"λs = {ls:g}: evaluating in {evals / tag}")
            rows = evaluate(evals / tag, eval_config)
            write_alignment_reports(evals / tag, rows, eval_config)  # the model card of an exported λs reads them
        summary = summarize_alignment(rows, eval_config)[0]
        results.append((ls, summary, rows))
    base = next((r for r in results if r[0] == 0.0), None)
    lines = ["Shape-loss ablation: alignment to the paper's pose, hard long sleeves; IoU after 10 / 36 actions, "
             "mean ± s.e.; paired difference of the IoU after 36 against λs = 0.", "",
             "| λs | IoU after 10 | IoU after 36 | paired vs λs = 0 | scenes |", "| --- | --- | --- | --- | --- |"]
    for ls, s, rows in results:
        paired = "—"
        if base is not None and ls != 0.0:
            diff = paired_final_coverage(rows, "action_field", base[2], "action_field", "ious")
            paired = f"{diff[0].difference:+.3f} ± {diff[0].se:.3f}" if diff else "—"
        lines.append(f"| {ls:g} | {s.iou_early:.3f} ± {s.iou_early_se:.3f} | {s.iou_late:.3f} ± {s.iou_late_se:.3f} "
                     f"| {paired} | {s.n} |")
    lines += ["", "Paper (its simulator): λs 0 / 1 / 10 / 25 / 100: 0.482 / 0.506 / 0.530 / 0.560 / 0.537 after 10, "
              "0.536 / 0.557 / 0.612 / 0.621 / 0.573 after 36."]
    out.parent.mkdir(parents=True, exist_ok=True)
    out.with_suffix(".md").write_text("\n".join(lines) + "\n")
    _plot(results, out.with_suffix(".png"))
    typer.echo("\n".join(lines))
    typer.echo(f"wrote {out.with_suffix('.md')} and {out.with_suffix('.png')}")


def finished_rows(folder: Path, config) -> list[dict] | None:
    """The action-field rows of a whole evaluation in ``folder`` (every scene of ``config``'s categories and
    difficulties) made with its outcome settings (scenes, actions, physics), or None when any is missing or differs."""
    import json

    from robot_app.evaluation import read_results, same_outcome_settings

    path = folder / "config.json"
    if not path.exists():
        return None
    before = json.loads(path.read_text())
    same = same_outcome_settings(before, config) and before.get("first_seed") == config.first_seed
    rows = [r for r in read_results(folder) if r.get("policy") == "action_field" and r.get("difficulty") in config.difficulties
            and r.get("category") in config.categories and r.get("seed", -1) - config.first_seed in range(config.scenes)]
    whole = len(rows) == config.scenes * len(config.categories) * len(config.difficulties)
    return rows if same and whole else None


def _plot(results, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paper = {0: (0.482, 0.536), 1: (0.506, 0.557), 10: (0.530, 0.612), 25: (0.560, 0.621), 100: (0.537, 0.573)}
    fig, ax = plt.subplots(figsize=(5.5, 3.6))
    xs = [str(f"{ls:g}") for ls, _, _ in results]
    ax.errorbar(xs, [s.iou_late for _, s, _ in results], yerr=[s.iou_late_se for _, s, _ in results], marker="o",
                capsize=3, label="this cell, after 36")
    ax.errorbar(xs, [s.iou_early for _, s, _ in results], yerr=[s.iou_early_se for _, s, _ in results], marker="s",
                capsize=3, label="this cell, after 10")
    known = [(str(f"{ls:g}"), paper[ls]) for ls, _, _ in results if ls in paper]
    if known:
        ax.plot([k for k, _ in known], [v[1] for _, v in known], "k--", marker="x", label="paper, after 36")
    ax.set_xlabel("λs (shape-loss weight)")
    ax.set_ylabel("IoU with the target")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


@ablation_app.command("learning-curve")
@stops_cleanly("each point finished is in its --runs and --evals folders; the same command resumes")
def learning_curve(
    data: Annotated[list[Path], typer.Option(help="Stores to train on (repeat), e.g. data/long_sleeve_expert.")],
    fractions: Annotated[str, typer.Option(help="Comma-separated shares of the scene seeds, one model each.")] = "0.125,0.25,0.5,1",
    max_seeds: Annotated[int, typer.Option(help="Pin the curve to the stores' first N scene seeds (0: all they hold now).", min=0)] = 0,
    training_seeds: Annotated[Optional[str], typer.Option(help="Comma-separated training seeds, one run each a point (runs of one recipe can end far apart in trials); default: the recipe's seed.")] = None,
    config: Annotated[Path, typer.Option(help="Training recipe of every point.")] = Path("configs/experiments/field_score.toml"),
    epochs: Annotated[Optional[int], typer.Option(help="Override the recipe's epochs.", min=1)] = None,
    threads: Annotated[Optional[int], typer.Option(help="Training threads.", min=1)] = None,
    bf16: Annotated[Optional[bool], typer.Option("--bf16/--fp32", help="Override the recipe's bf16 autocast.")] = None,
    runs: Annotated[Path, typer.Option(help="Training folders: RUNS/f<share> (the recipe's seed), RUNS/f<share>_seed<N>.")] = Path("runs/learning_curve"),
    evals: Annotated[Path, typer.Option(help="Evaluation folders, named as the training folders.")] = Path("results/evaluations/learning_curve"),
    baseline: Annotated[Path, typer.Option(help="Evaluation folder with the heuristic and the shipped action field on the same scenes.")] = Path("results/evaluations/smoothing"),
    categories: Annotated[str, typer.Option(help="Comma-separated garment categories (hard scenes).")] = "long_sleeve,tshirt",
    scenes: Annotated[int, typer.Option(help="Evaluation scenes per category.", min=2)] = 30,
    workers: Annotated[int, typer.Option(help="Evaluation worker processes.", min=1)] = 2,
    out: Annotated[Path, typer.Option(help="Table (.md), plot (.png) and figures (.json) are written here, without suffix.")] = Path("results/tables/learning_curve"),
) -> None:
    """Train the action field from scratch on growing shares of a store, evaluate each on the same hard scenes,
    and plot final coverage against the labelled pulls (does more data still pay?); with several --training-seeds
    each point is the mean of its runs."""
    import json

    import numpy as np

    from policies.store import DataStore
    from policies.train import train
    from policies.train_config import load_train_config
    from robot_app.evaluation import EvalConfig, evaluate
    from robot_app.eval_summary import write_reports
    from robot_app.learning_curve import (CurvePoint, baseline_rows, finals, fractions_of, mean_over_runs,
                                          per_category, pooled, point_config, run_tag, training_facts,
                                          training_seeds_of, write_curve)

    shares = fractions_of(fractions)
    recipe_seed = load_train_config(config).seed
    run_seeds = training_seeds_of(training_seeds) if training_seeds else [recipe_seed]
    held = sum(len(set(DataStore.open(p).read_scenes(with_images=False)["seed"].tolist())) for p in data)
    seeds = max_seeds or held
    if seeds > held:
        raise ConfigError(f"--max-seeds {seeds}: the stores hold {held} scene seeds")
    typer.echo(f"learning curve over the first {seeds} scene seeds of {', '.join(map(str, data))}")
    base = EvalConfig(categories=tuple(c for c in categories.split(",") if c), difficulties=("hard",), scenes=scenes,
                      workers=workers)
    reference_rows = baseline_rows(baseline, base)
    heuristic = finals(reference_rows, "heuristic", base)

    def run_point(share: float, run_seed: int) -> tuple[dict, dict]:
        """One training run of a point, and its evaluation (read back when both are finished)."""
        tag = run_tag(share, run_seed, recipe_seed)
        last, facts_file = runs / tag / "last.pt", evals / tag / "training.json"
        trained = training_facts(last) if last.exists() else {}
        if trained:
            pinned = trained.get("max_seeds")
            if pinned not in (None, seeds):
                raise ConfigError(f"{runs / tag} was trained on the first {pinned} scene seeds, not {seeds}: pass "
                                  f"--max-seeds {pinned}, or another --runs")
        cfg = load_train_config(config, {"epochs": epochs, "threads": threads, "bf16": bf16, "data_fraction": share,
                                         "max_seeds": seeds, "seed": run_seed})
        evaluation = point_config(base, last)
        finished = finished_rows(evals / tag, evaluation)
        if finished is not None and facts_file.exists() and not last.exists():
            typer.echo(f"{tag}: reading the finished evaluation in {evals / tag} ({runs / tag} holds no model)")
            return finals(finished, "action_field", evaluation), json.loads(facts_file.read_text())
        typer.echo(f"{tag}: training in {runs / tag}")
        last = train(data, runs / tag, cfg, progress=typer.echo)
        facts = {k: v for k, v in training_facts(last).items() if k != "max_seeds"}
        typer.echo(f"{tag}: {facts.get('samples')} labelled pulls; evaluating in {evals / tag}")
        rows = evaluate(evals / tag, evaluation)
        write_reports(evals / tag, rows, evaluation)
        facts_file.write_text(json.dumps({**facts, "fraction": share, "max_seeds": seeds, "training_seed": run_seed},
                                         indent=2) + "\n")
        return finals(rows, "action_field", evaluation), facts

    points = []
    for share in shares:
        done = [run_point(share, s) for s in run_seeds]
        each = [values for values, _ in done]
        facts = done[0][1]
        values = mean_over_runs(each)
        points.append(CurvePoint(share, int(facts.get("samples", 0)), int(facts.get("seeds", 0)),
                                 pooled("action_field", values, heuristic), per_category(values),
                                 tuple(float(np.mean(list(v.values()))) for v in each)))
    references = [pooled("heuristic", heuristic, heuristic),
                  pooled("action field (shipped)", finals(reference_rows, "action_field", base), heuristic)]
    written = write_curve(points, references, base, out)
    typer.echo(out.with_suffix(".md").read_text())
    typer.echo("wrote " + ", ".join(map(str, written)))

