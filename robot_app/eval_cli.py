"""``robot-app eval``: policies side by side on the same seeded scenes."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, NamedTuple, Optional

import typer

from drivers.errors import ConfigError
from robot_app.cli_options import say_if_trained_for_another_task
from robot_app.long_jobs import stops_cleanly


def _names(text: str, allowed: tuple[str, ...], what: str) -> tuple[str, ...]:
    names = tuple(n.strip() for n in text.split(",") if n.strip())
    bad = [n for n in names if n not in allowed]
    if bad or not names:
        raise ConfigError(f"unknown {what} {', '.join(bad) or '(none)'}; choose from {', '.join(allowed)}")
    return names


def eval_cmd(
    out: Annotated[Path, typer.Option(help="Results folder; rerun with the same folder to resume.")] = Path("runs/eval"),
    policies: Annotated[str, typer.Option(help="Comma-separated: action_field (mirror-averaged), action_field_single (one image), spatial_action_map, heuristic, random, oracle (best of 16 tried pulls; ~12 s a step), oracle_expected (the oracle's pulls ranked by 3 nudged copies each; ~4x the oracle's time).")] = "action_field,heuristic,random",
    categories: Annotated[Optional[str], typer.Option(
        help="Comma-separated garment categories (default long_sleeve,tshirt; none when --garment-file is given).")] = None,
    garment_file: Annotated[Optional[list[Path]], typer.Option(
        help="An outline of your own (JSON polygon in metres, as run-trial takes), evaluated as a category named "
             "by the file's stem; repeat for several.")] = None,
    difficulties: Annotated[str, typer.Option(help="Comma-separated: hard, easy.")] = "hard",
    scenes: Annotated[int, typer.Option(help="Scenes per category and difficulty.", min=1)] = 30,
    first_seed: Annotated[int, typer.Option(help="First scene seed (evaluation seeds start at 1,000,000).", min=0)] = 1_000_000,
    task: Annotated[str, typer.Option(help="smooth (coverage tables) or align (IoU with the paper's target pose after 10 and 36 actions).")] = "smooth",
    max_actions: Annotated[Optional[int], typer.Option(help="Actions per trial at most (default 10; 36 for --task align).", min=1)] = None,
    plateau_actions: Annotated[Optional[int], typer.Option(help="Stop a trial after this many actions without gain (0: never; default 3, 10 for --task align).", min=0)] = None,
    repeat_radius_px: Annotated[float, typer.Option(help="A pull that gained nothing is tried again within this many pixels of its start only when nothing else is left (0: off).", min=0.0)] = 32.0,
    workers: Annotated[int, typer.Option(help="Worker processes.", min=1)] = 2,
    checkpoint: Annotated[Optional[Path], typer.Option(help="Action-field checkpoint (default: the shipped one).")] = None,
    sam_checkpoint: Annotated[Optional[Path], typer.Option(
        help="Spatial-action-map checkpoint (default: policies/checkpoints/spatial_action_map.pt).")] = None,
    replace: Annotated[bool, typer.Option(
        help="Results in OUT of a named policy made with other weights are moved to OUT/replaced/ and run again.")] = False,
    backend: Annotated[str, typer.Option(help="Runtime of the learned policies: auto (OpenVINO when installed), openvino (bf16 on AMX, else f32), torch.")] = "auto",
    pull_length_scale: Annotated[float, typer.Option(help="Smoothing: the action field's and the heuristic's pull lengths times this (0.25-4).", min=0.25, max=4.0)] = 1.0,
    physics: Annotated[str, typer.Option(
        help="Changes to the simulated cell's physics, e.g. 'friction_cone=elliptic impratio=10' "
             "(docs/simulation.md); results then describe that cell, not today's.")] = "",
    depth_noise_mm: Annotated[float, typer.Option(
        help="The simulated camera's RMS depth error at the table, mm, as a stereo camera's (a RealSense at "
             "1.25 m: 3-6 mm unfiltered); 0: exact depth.")] = 0.0,
    targets: Annotated[str, typer.Option(help="--task align: paper (the paper's pose) or random (a pose per scene, drawn from its seed; the action field then needs a target-conditioned model, policies/checkpoints/action_field_align_any.pt by default).")] = "paper",
) -> None:
    """Run policies on the same seeded scenes; write Markdown, CSV, JSON and a coverage plot."""
    from tqdm import tqdm

    from mock_hardware.garments import CATEGORIES
    from policies.inference import resolve_backend
    from policies.registry import check_task, learned, length_scale_for
    from robot_app.evaluation import EvalConfig, checkpoint_path, evaluate, read_results
    from robot_app.eval_summary import markdown_table, summarize, write_reports
    from robot_app.trial_setup import POLICIES, make_policy

    from trials.stopping import StopRule

    from robot_app.evaluation import outline_categories

    align = check_task(task) == "align"
    garment_files, garment_digests = outline_categories(garment_file or [])
    if categories is None:  # by default the catalogue's first two garments, unless outline files are given
        catalogue: tuple[str, ...] = () if garment_files else ("long_sleeve", "tshirt")
    else:
        catalogue = _names(categories, tuple(CATEGORIES), "category")
    default = StopRule.for_task(task)
    max_actions = default.max_actions if max_actions is None else max_actions
    plateau_actions = default.plateau_actions if plateau_actions is None else plateau_actions
    config = EvalConfig(
        task=task,
        policies=_names(policies, POLICIES, "policy"),
        categories=catalogue + tuple(garment_files),
        garment_files=garment_files, garment_digests=garment_digests,
        difficulties=_names(difficulties, ("hard", "easy"), "difficulty"),
        scenes=scenes, first_seed=first_seed, max_actions=max_actions, plateau_actions=plateau_actions,
        repeat_radius_px=repeat_radius_px,
        checkpoint=str(checkpoint) if checkpoint else None,
        sam_checkpoint=str(sam_checkpoint) if sam_checkpoint else None, workers=workers,
        backend=resolve_backend(backend), pull_length_scale=pull_length_scale, targets=targets,
        physics_changes=physics, depth_noise_mm=depth_noise_mm,
    )
    if pull_length_scale != 1.0 and align:
        raise ConfigError("--pull-length-scale is for smoothing; alignment pulls are as long as the target asks")
    if targets != "paper" and not align:
        raise ConfigError("--targets is for alignment: add --task align")
    if targets == "random":
        from policies.checkpoint import takes_target

        for name in learned(config.policies):
            weights = checkpoint_path(name, config)
            if weights is not None and weights.exists() and not takes_target(weights):
                raise ConfigError(f"{name}'s checkpoint {weights} was trained for the paper's pose only; random "
                                  "targets need a target-conditioned one (--checkpoint, docs/alignment.md)")
    for name in learned(config.policies):  # a missing checkpoint fails here, before any scene runs
        make_policy(name, 0, checkpoint_path(name, config), config.backend, config.task,
                    length_scale_for(name, pull_length_scale))
        named = sam_checkpoint if name == "spatial_action_map" else checkpoint  # the shipped files match their task
        say_if_trained_for_another_task(named, config.task)
    from robot_app.alignment_report import alignment_table, summarize_alignment, write_alignment_reports
    from robot_app.seed_failures import SeedFailures

    def reports(rows: list[dict]) -> list[Path]:
        return write_alignment_reports(out, rows, config) if align else write_reports(out, rows, config)

    # A scene of the oracles takes most of an hour: say where its steps can be watched meanwhile.
    typer.echo(f"each trial's steps are written as they end to {out}/trials/<garment>_<difficulty>_<seed>_<policy>/"
               "trial.jsonl (`robot-app replay --summary` reads one)", err=True)
    bar = tqdm(total=len(config.scene_jobs()), unit="scene")
    resumed_at: int | None = None

    def progress(done: int, total: int) -> None:
        nonlocal resumed_at
        bar.n = done
        bar.refresh()
        if resumed_at is None:
            resumed_at = done  # the first call counts the scenes an earlier run finished
        elif done < total:
            reports(read_results(out))  # a run stopped before its end leaves the tables of what it finished

    failures = SeedFailures(out, "trial")
    with stops_cleanly(f"the trials finished are in {out} (and its tables); the same command resumes"):
        rows = evaluate(out, config, progress, replace=replace, failures=failures)
    bar.close()
    written = reports(rows)
    if align:
        typer.echo(alignment_table(summarize_alignment(rows, config), config))
    else:
        typer.echo(markdown_table(summarize(rows, config), config))
    typer.echo("wrote " + ", ".join(str(p) for p in written))
    failures.finish()  # after the reports: the tables hold every trial that did finish


class _FolderRun(NamedTuple):
    """One FOLDER:POLICY of `compare`: which side it is on, its rows and what its config.json recorded."""
    side: int
    spec: str
    rows: list[dict]
    policy: str
    physics: int
    task: str


def compare_cmd(
    a: Annotated[str, typer.Argument(help="FOLDER:POLICY, e.g. results/evaluations/oracle:action_field; several, "
                                          "comma-separated (runs of one recipe): each scene's mean over them")],
    b: Annotated[str, typer.Argument(help="FOLDER:POLICY, e.g. results/evaluations/smoothing:heuristic; "
                                          "several, comma-separated, as for A")],
) -> None:
    """Paired final coverage (final IoU for alignment folders) of two policies over the scenes both ran."""
    import json

    from policies.store import recorded_physics_version
    from robot_app.evaluation import read_results
    from robot_app.eval_summary import mean_over_runs, paired_final_coverage

    runs: list[_FolderRun] = []
    for side, specs in ((0, a), (1, b)):
        for spec in specs.split(","):
            folder, _, policy = spec.strip().rpartition(":")
            if not folder or not policy:
                raise ConfigError(f"{spec!r}: give FOLDER:POLICY")
            config = Path(folder) / "config.json"
            settings = json.loads(config.read_text()) if config.exists() else {}
            runs.append(_FolderRun(side, spec, read_results(Path(folder)), policy,
                                   recorded_physics_version(settings), settings.get("task", "smooth")))
    first = runs[0]
    for run in runs[1:]:
        if run.physics != first.physics:
            raise ConfigError(f"{first.spec} and {run.spec} ran on different physics (physics_version {first.physics} "
                              f"and {run.physics}): their scenes differ")
        if run.task != first.task:
            raise ConfigError(f"{first.spec} is a {first.task} folder and {run.spec} a {run.task} one: "
                              f"compare folders of one task")
    metric = "ious" if first.task == "align" else "coverages"
    sides = []
    for side in (0, 1):
        of_side = [(run.rows, run.policy) for run in runs if run.side == side]
        sides.append(of_side[0] if len(of_side) == 1 else (mean_over_runs(of_side, metric), "mean"))
    rows = paired_final_coverage(sides[0][0], sides[0][1], sides[1][0], sides[1][1], metric)
    if not rows:
        raise ConfigError(f"{a} and {b} share no finished scene")
    typer.echo(f"final {'IoU' if metric == 'ious' else 'coverage'}")
    typer.echo(f"| task | scenes | {a} | {b} | paired difference |")
    typer.echo("| --- | --- | --- | --- | --- |")
    for r in rows:
        typer.echo(f"| {f'{r.category} {r.difficulty}'.strip()} | {r.n} | {r.mean_a:.3f} | {r.mean_b:.3f} | "
                   f"{r.difference:+.3f} ± {r.se:.3f} |")
